/* test_alloc.c - the plan owns every buffer and nothing allocates per call
 * after the first (issue 12, docs/redesign.md): every estimate call kind
 * (each method, with and without a mask; batches; robust with each loss;
 * auto; depth; rotation given T; moments) runs once to make what a plan
 * makes lazily (the robust buffers and tile scratch), then twice more while
 * counted:
 *  - OpenCL buffers (fault_inject.h's clCreateBuffer): the only ones made
 *    are the read-only zero-copy wraps of the caller's flow and mask (the
 *    binding, plan.c: an object, no data), the same number each call;
 *  - host memory: malloc / calloc / realloc called from libflowmotion or
 *    LAPACKE (whose row-major drivers allocate at every call; solve.c uses
 *    its work interfaces) must be zero. The counting malloc is this
 *    executable's (it forwards to glibc's __libc_malloc and attributes a
 *    call by its return address to the loaded object holding it); it is
 *    left out under AddressSanitizer, whose own malloc it would replace
 *    (the OpenCL count still runs there). */
#define _GNU_SOURCE
#include <link.h>

#include "test_util.h"
#include "fault_inject.h"

#if defined(__SANITIZE_ADDRESS__)
#define COUNT_HOST 0
#else
#define COUNT_HOST 1
#endif

#if COUNT_HOST
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);

static struct {
    uintptr_t lo, hi;
} ranges[8];
static int nranges;
static volatile int counting;
static long host_allocs;

static void count_caller(const void *ret)
{
    if (!counting)
        return;
    const uintptr_t a = (uintptr_t)ret;
    for (int i = 0; i < nranges; ++i)
        if (a >= ranges[i].lo && a < ranges[i].hi)
            ++host_allocs;
}

void *malloc(size_t n)
{
    count_caller(__builtin_return_address(0));
    return __libc_malloc(n);
}
void *calloc(size_t n, size_t k)
{
    count_caller(__builtin_return_address(0));
    return __libc_calloc(n, k);
}
void *realloc(void *p, size_t n)
{
    count_caller(__builtin_return_address(0));
    return __libc_realloc(p, n);
}

/* the address ranges of the loaded libflowmotion and liblapacke */
static int find_ranges(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    (void)data;
    const char *name = info->dlpi_name ? info->dlpi_name : "";
    if (!strstr(name, "libflowmotion") && !strstr(name, "liblapacke"))
        return 0;
    for (int k = 0; k < info->dlpi_phnum && nranges < 8; ++k) {
        const ElfW(Phdr) *ph = &info->dlpi_phdr[k];
        if (ph->p_type != PT_LOAD || !(ph->p_flags & PF_X))
            continue;
        ranges[nranges].lo = info->dlpi_addr + ph->p_vaddr;
        ranges[nranges].hi = info->dlpi_addr + ph->p_vaddr + ph->p_memsz;
        ++nranges;
    }
    return 0;
}
#endif

typedef struct {
    const char *what;
    fm_method method;
    int kind; /* 0 estimate, 1 batch, 2 robust, 3 depth, 4 rotation given, 5 moments */
    fm_robust loss;
    int masked;
} call;

static fm_plan *plan;
static const float *flows3;
static const uint8_t *mask;
static float depth[64 * 48], weights[64 * 48];

static fm_status run(const call *c)
{
    fm_motion m[3];
    const uint8_t *mk = c->masked ? mask : NULL;
    size_t done = 0;
    switch (c->kind) {
    case 0: return fm_plan_estimate(plan, c->method, flows3, mk, &m[0]);
    case 1: return fm_plan_estimate_batch(plan, c->method, flows3, 3, 0, NULL, 0, m, &done);
    case 2:
        return fm_plan_estimate_robust(plan, c->method, flows3, mk, c->loss, &m[0], weights);
    case 3: {
        const double T[3] = {0.3, -0.2, 0.93}, om[3] = {0.002, -0.001, 0.003};
        memset(&m[0], 0, sizeof m[0]);
        memcpy(m[0].T, T, sizeof T);
        memcpy(m[0].omega, om, sizeof om);
        return fm_plan_depth(plan, flows3, mk, &m[0], depth);
    }
    case 4: {
        const double T[3] = {0.2, -0.1, 1.0};
        return fm_plan_rotation_given(plan, flows3, mk, T, &m[0]);
    }
    default: {
        fm_moments mo;
        return fm_plan_moments(plan, flows3, mk, &mo);
    }
    }
}

static void check_call(const call *c)
{
    CHECK_OK(run(c)); /* the first call may make the plan's lazy buffers */
    long made[2], wrapped[2], host[2] = {0, 0};
    for (int r = 0; r < 2; ++r) {
        const long b0 = fi_buffers_made, w0 = fi_buffers_wrapped;
#if COUNT_HOST
        host_allocs = 0;
        counting = 1;
#endif
        fm_status s = run(c);
#if COUNT_HOST
        counting = 0;
        host[r] = host_allocs;
#endif
        CHECK_OK(s);
        made[r] = fi_buffers_made - b0;
        wrapped[r] = fi_buffers_wrapped - w0;
    }
    const int ok = made[0] == wrapped[0] && made[1] == wrapped[1] && wrapped[0] == wrapped[1] &&
                   host[0] == 0 && host[1] == 0;
    if (!ok) {
        fprintf(stderr,
                "%s %s%s: per call %ld, %ld buffer(s) made, of them %ld, %ld wraps of the "
                "caller's arrays; %ld, %ld host allocation(s) by the library\n",
                c->what, fm_method_name(c->method), c->masked ? " (masked)" : "", made[0],
                made[1], wrapped[0], wrapped[1], host[0], host[1]);
        ++fm_test_failures;
    }
}

int main(void)
{
    const int w = 64, h = 48;
    const fm_camera cam = {70, 72, 31.5, 24.0};
    const double T[3] = {0.3, -0.2, 0.93}, om[3] = {0.002, -0.001, 0.003};
    float *f3 = malloc(sizeof(float) * 6 * w * h);
    for (int i = 0; i < 3; ++i)
        fm_test_flow(w, h, &cam, T, om, 2 + i, 8, f3 + (size_t)i * 2 * w * h);
    uint8_t *mk = malloc((size_t)w * h);
    for (int i = 0; i < w * h; ++i) /* a 12 x 10 hole */
        mk[i] = (uint8_t)!(i % w >= 20 && i % w < 32 && i / w >= 10 && i / w < 20);
    flows3 = f3;
    mask = mk;
    fm_context *ctx = fm_test_context();
    CHECK_OK(fm_plan_create(ctx, w, h, &cam, NULL, &plan));
    if (!plan)
        return fm_test_finish("test_alloc");
#if COUNT_HOST
    dl_iterate_phdr(find_ranges, NULL);
    CHECK(nranges >= 1); /* libflowmotion at least */
#else
    printf("test_alloc: AddressSanitizer build: host allocations not counted\n");
#endif
    for (fm_method m = 0; m < 64; ++m) {
        const char *name = fm_method_name(m);
        if (!name || !name[0] || strcmp(name, "unknown") == 0)
            continue;
        for (int masked = 0; masked <= 1; ++masked)
            check_call(&(call){"estimate", m, 0, FM_ROBUST_NONE, masked});
    }
    const fm_method batch[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_BH_GENERAL,
                               FM_METHOD_SUBSPACE_BIASED};
    for (size_t i = 0; i < sizeof batch / sizeof batch[0]; ++i)
        check_call(&(call){"batch", batch[i], 1, FM_ROBUST_NONE, 0});
    const fm_method robust[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_BH_ROTATION,
                                FM_METHOD_BH_GENERAL, FM_METHOD_BH_ML2,
                                FM_METHOD_SUBSPACE_WHITENED, FM_METHOD_SUBSPACE_OPTIMIZED};
    const fm_robust losses[] = {FM_ROBUST_HUBER, FM_ROBUST_CAUCHY, FM_ROBUST_TUKEY};
    for (size_t i = 0; i < sizeof robust / sizeof robust[0]; ++i)
        for (size_t l = 0; l < 3; ++l)
            check_call(&(call){"robust", robust[i], 2, losses[l], 1});
    check_call(&(call){"robust", FM_METHOD_AUTO, 2, FM_ROBUST_TUKEY, 1});
    for (int k = 3; k <= 5; ++k)
        for (int masked = 0; masked <= 1; ++masked)
            check_call(&(call){k == 3 ? "depth" : k == 4 ? "rotation_given" : "moments",
                               FM_METHOD_BH_TRANSLATION, k, FM_ROBUST_NONE, masked});
    fm_plan_destroy(plan);
    fm_context_destroy(ctx);
    free(f3);
    free(mk);
    return fm_test_finish("test_alloc");
}
