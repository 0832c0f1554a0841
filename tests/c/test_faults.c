/* test_faults.c - failures of the OpenCL driver (issue 7): kernel build
 * failure, out-of-memory on buffer creation, a device that is not there or
 * not available, failing launches, reads, writes and maps. Each must give
 * a clear status and message, release everything the failing call had
 * created (OpenCL objects counted by fault_inject.h; host memory by ASan in
 * the sanitizer build), and leave the context and the plan usable: the
 * next call gives the same answer as before the fault, bit for bit.
 *
 * Every fault is swept over every call site: "fail the n-th call of F"
 * for n = 1, 2, ... until the operation makes fewer than n calls of F.
 *
 * The first robust call on a plan, which allocates the robust buffers, needs
 * a fresh plan per fault: test_known_findings.c (K3) sweeps it.
 *
 * Reference counts (issue 10): a plan and a flow plan whose context was
 * destroyed first go through the same sweeps; the context's OpenCL objects
 * must live exactly as long as its last holder, also when plan creation
 * fails half-way (each failure releases the reference it took: otherwise the
 * context would never be freed and the final count would not be zero). */
#include "test_util.h"
#include "fault_inject.h"

static long sweeps, injected_total;

static const fm_method all_methods[] = {
    FM_METHOD_BH_TRANSLATION,    FM_METHOD_BH_ROTATION,       FM_METHOD_BH_LAGRANGE,
    FM_METHOD_BH_GENERAL,        FM_METHOD_BH_ML2,            FM_METHOD_BH_TRANSLATION_WZ,
    FM_METHOD_BH_TRANSLATION_UV, FM_METHOD_SUBSPACE_BIASED,   FM_METHOD_SUBSPACE_DITHERED,
    FM_METHOD_SUBSPACE_UNBIASED, FM_METHOD_SUBSPACE_WHITENED, FM_METHOD_SUBSPACE_OPTIMIZED};
#define NALL (sizeof all_methods / sizeof all_methods[0])

/* the code each fault injects, and the status it must become */
static cl_int fault_code(int f)
{
    switch (f) {
    case FI_CREATE_BUFFER: return CL_MEM_OBJECT_ALLOCATION_FAILURE;
    case FI_CREATE_QUEUE: case FI_CREATE_KERNEL: case FI_CREATE_PROGRAM: return CL_OUT_OF_HOST_MEMORY;
    case FI_BUILD_PROGRAM: return CL_BUILD_PROGRAM_FAILURE;
    case FI_CREATE_CONTEXT: return CL_DEVICE_NOT_AVAILABLE;
    case FI_PLATFORM_IDS: return -1001; /* CL_PLATFORM_NOT_FOUND_KHR */
    default: return CL_OUT_OF_RESOURCES;
    }
}
static fm_status expected_status(int f)
{
    switch (f) {
    case FI_BUILD_PROGRAM: return FM_ERR_BUILD_FAILED;
    case FI_CREATE_CONTEXT: return FM_ERR_OPENCL;
    case FI_PLATFORM_IDS: return FM_ERR_NO_PLATFORM;
    default: return FM_ERR_OUT_OF_MEMORY;
    }
}

/* ---- the calls under test: each returns its status and fills a result --- */
typedef struct {
    fm_plan *plan;
    int w, h;
    const float *flow, *flows3;
    const uint8_t *mask;
    fm_method method;
    int kind; /* 0 estimate, 1 batch, 2 robust, 3 depth, 4 given, 5 moments */
} call;

typedef struct {
    fm_motion m[3];
    size_t done;
    float depth[64 * 48];
    fm_moments mo;
} result;

static fm_status run(const call *c, result *r)
{
    memset(r, 0, sizeof *r);
    switch (c->kind) {
    case 0: return fm_plan_estimate(c->plan, c->method, c->flow, c->mask, &r->m[0]);
    case 1:
        return fm_plan_estimate_batch(c->plan, c->method, c->flows3, 3, 0, NULL, 0, r->m,
                                      &r->done);
    case 2:
        return fm_plan_estimate_robust(c->plan, c->method, c->flow, c->mask, FM_ROBUST_HUBER,
                                       &r->m[0], NULL);
    case 3: {
        fm_motion m;
        fm_status s = fm_plan_estimate(c->plan, FM_METHOD_SUBSPACE_WHITENED, c->flow, c->mask,
                                       &m);
        return s != FM_OK ? s : fm_plan_depth(c->plan, c->flow, c->mask, &m, r->depth);
    }
    case 4: {
        const double T[3] = {0.2, -0.1, 1.0};
        return fm_plan_rotation_given(c->plan, c->flow, c->mask, T, &r->m[0]);
    }
    default: return fm_plan_moments(c->plan, c->flow, c->mask, &r->mo);
    }
}

static const char *kind_name(int k)
{
    static const char *n[] = {"estimate", "batch", "robust", "depth", "rotation_given",
                              "moments"};
    return n[k];
}

/* every fault at every call site of one call; the plan must come back */
static void sweep_call(const call *c)
{
    static const int faults[] = {FI_CREATE_BUFFER, FI_ENQUEUE_KERNEL, FI_READ_BUFFER,
                                 FI_WRITE_BUFFER, FI_MAP_BUFFER, FI_FILL_BUFFER};
    result ref, got;
    CHECK_OK(run(c, &ref));
    const long live = fi_live_total();
    for (size_t fi = 0; fi < sizeof faults / sizeof faults[0]; ++fi) {
        const int f = faults[fi];
        for (long n = 1; n < 100000; ++n) {
            fi_arm(f, n, fault_code(f));
            fm_status s = run(c, &got);
            const int fired = !fi_pending(f);
            fi_disarm_all();
            if (!fired) {
                CHECK(s == FM_OK);
                break;
            }
            ++sweeps;
            if (s != expected_status(f) || fm_last_error()[0] == '\0') {
                fprintf(stderr, "%s %s: fault %s #%ld gave %d (%s), expected %d; message: %s\n",
                        kind_name(c->kind), fm_method_name(c->method), fi_names[f], n, (int)s,
                        fm_status_string(s), (int)expected_status(f), fm_last_error());
                ++fm_test_failures;
            }
            if (fi_live_total() != live) {
                fprintf(stderr, "%s %s: fault %s #%ld left %ld OpenCL object(s) behind\n",
                        kind_name(c->kind), fm_method_name(c->method), fi_names[f], n,
                        fi_live_total() - live);
                ++fm_test_failures;
            }
            if (c->kind == 1) { /* the batch keeps what finished before the fault */
                CHECK(got.done <= 3);
                for (size_t i = 0; i < got.done; ++i)
                    CHECK(memcmp(&got.m[i], &ref.m[i], sizeof got.m[i]) == 0);
            }
            /* the same plan, no fault: the same answer as before */
            fm_status s2 = run(c, &got);
            if (s2 != FM_OK || memcmp(&got, &ref, sizeof got) != 0) {
                fprintf(stderr, "%s %s: after fault %s #%ld the plan gave %d and %s result\n",
                        kind_name(c->kind), fm_method_name(c->method), fi_names[f], n, (int)s2,
                        s2 == FM_OK ? "a different" : "no");
                ++fm_test_failures;
            }
        }
    }
}

/* plan creation: every fault at every call site */
static void sweep_plan_create(fm_context *ctx, const fm_camera *cam, const float *flow,
                              const fm_motion *want)
{
    static const int faults[] = {FI_CREATE_QUEUE, FI_CREATE_KERNEL, FI_CREATE_BUFFER,
                                 FI_WRITE_BUFFER, FI_ENQUEUE_KERNEL, FI_READ_BUFFER};
    const long live = fi_live_total();
    for (size_t fi = 0; fi < sizeof faults / sizeof faults[0]; ++fi) {
        const int f = faults[fi];
        for (long n = 1; n < 1000; ++n) {
            fm_plan *p = (fm_plan *)0x1;
            fi_arm(f, n, fault_code(f));
            fm_status s = fm_plan_create(ctx, 64, 48, cam, NULL, &p);
            const int fired = !fi_pending(f);
            fi_disarm_all();
            if (!fired) {
                CHECK(s == FM_OK);
                fm_plan_destroy(p);
                break;
            }
            ++sweeps;
            if (s != expected_status(f) || p != NULL || fm_last_error()[0] == '\0') {
                fprintf(stderr, "fm_plan_create: fault %s #%ld gave %d, *out %p; message: %s\n",
                        fi_names[f], n, (int)s, (void *)p, fm_last_error());
                ++fm_test_failures;
                if (s == FM_OK)
                    fm_plan_destroy(p);
            }
            if (fi_live_total() != live) {
                fprintf(stderr, "fm_plan_create: fault %s #%ld left %ld OpenCL object(s)\n",
                        fi_names[f], n, fi_live_total() - live);
                ++fm_test_failures;
            }
        }
    }
    /* the context still makes working plans */
    fm_plan *p = NULL;
    fm_motion m;
    CHECK_OK(fm_plan_create(ctx, 64, 48, cam, NULL, &p));
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_GENERAL, flow, NULL, &m));
    CHECK(memcmp(&m, want, sizeof m) == 0);
    fm_plan_destroy(p);
}

/* context creation: a missing platform, an unavailable device, a failing
 * build, out of memory; then a working context */
static void sweep_context_create(const fm_camera *cam, const float *flow, const fm_motion *want)
{
    static const int faults[] = {FI_PLATFORM_IDS, FI_CREATE_CONTEXT, FI_CREATE_PROGRAM,
                                 FI_BUILD_PROGRAM};
    const long live = fi_live_total();
    for (size_t fi = 0; fi < sizeof faults / sizeof faults[0]; ++fi) {
        const int f = faults[fi];
        fm_context *c = (fm_context *)0x1;
        fi_arm(f, 1, fault_code(f));
        fm_status s = fm_context_create(NULL, &c);
        CHECK(!fi_pending(f));
        fi_disarm_all();
        ++sweeps;
        if (s != expected_status(f) || c != NULL || fm_last_error()[0] == '\0') {
            fprintf(stderr, "fm_context_create: fault %s gave %d, *out %p; message: %s\n",
                    fi_names[f], (int)s, (void *)c, fm_last_error());
            ++fm_test_failures;
        }
        if (f == FI_CREATE_CONTEXT)
            CHECK(strstr(fm_last_error(), "CL_DEVICE_NOT_AVAILABLE") != NULL);
        if (f == FI_BUILD_PROGRAM)
            CHECK(fm_last_cl_error() == CL_BUILD_PROGRAM_FAILURE);
        CHECK(fi_live_total() == live);
    }
    /* the same through the environment: a bad build option, a device that
     * does not exist; the process recovers each time */
    fm_context *c = NULL;
    setenv("FLOWMOTION_CL_OPTIONS", "-DFM_BLOCK=not_a_number", 1);
    CHECK_STATUS(fm_context_create(NULL, &c), FM_ERR_BUILD_FAILED);
    CHECK(c == NULL && fi_live_total() == live);
    unsetenv("FLOWMOTION_CL_OPTIONS");
    setenv("FLOWMOTION_DEVICE", "no-such-device-xyz", 1);
    CHECK_STATUS(fm_context_create(NULL, &c), FM_ERR_NO_DEVICE);
    setenv("FLOWMOTION_DEVICE", "99", 1);
    CHECK_STATUS(fm_context_create(NULL, &c), FM_ERR_NO_DEVICE);
    CHECK(strstr(fm_last_error(), "out of range") != NULL);
    unsetenv("FLOWMOTION_DEVICE");
    CHECK(c == NULL && fi_live_total() == live);
    CHECK_OK(fm_context_create(NULL, &c));
    fm_plan *p = NULL;
    fm_motion m;
    CHECK_OK(fm_plan_create(c, 64, 48, cam, NULL, &p));
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_GENERAL, flow, NULL, &m));
    CHECK(memcmp(&m, want, sizeof m) == 0);
    fm_plan_destroy(p);
    fm_context_destroy(c);
    CHECK(fi_live_total() == live);
}

/* Horn-Schunck flow plans: creation and runs under every fault */
static void sweep_flow_plan(fm_context *ctx)
{
    const int w = 40, h = 32;
    float *f0 = malloc(sizeof(float) * w * h), *f1 = malloc(sizeof(float) * w * h);
    float *ref = malloc(sizeof(float) * 2 * w * h), *got = malloc(sizeof(float) * 2 * w * h);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
            f0[y * w + x] = (float)(100 + 50 * sin(0.3 * x) * cos(0.25 * y));
            f1[y * w + x] = (float)(100 + 50 * sin(0.3 * (x - 1)) * cos(0.25 * y));
        }
    fm_hs_options o;
    fm_hs_options_init(&o);
    o.levels = 2;
    o.iterations = 5;
    fm_flow_plan *fp = NULL;
    CHECK_OK(fm_flow_plan_create(ctx, w, h, &o, &fp));
    if (!fp)
        return;
    CHECK_OK(fm_flow_plan_run(fp, f0, f1, ref));
    const long live = fi_live_total();
    static const int run_faults[] = {FI_ENQUEUE_KERNEL, FI_READ_BUFFER, FI_WRITE_BUFFER,
                                     FI_FILL_BUFFER};
    for (size_t fi = 0; fi < sizeof run_faults / sizeof run_faults[0]; ++fi) {
        const int f = run_faults[fi];
        for (long n = 1; n < 100000; ++n) {
            fi_arm(f, n, fault_code(f));
            fm_status s = fm_flow_plan_run(fp, f0, f1, got);
            const int fired = !fi_pending(f);
            fi_disarm_all();
            if (!fired)
                break;
            ++sweeps;
            if (s == FM_OK || fm_last_error()[0] == '\0') {
                fprintf(stderr, "fm_flow_plan_run: fault %s #%ld gave %d\n", fi_names[f], n,
                        (int)s);
                ++fm_test_failures;
            }
            CHECK(fi_live_total() == live);
            CHECK_OK(fm_flow_plan_run(fp, f0, f1, got));
            if (memcmp(got, ref, sizeof(float) * 2 * w * h) != 0) {
                fprintf(stderr, "fm_flow_plan_run: after fault %s #%ld a different flow\n",
                        fi_names[f], n);
                ++fm_test_failures;
            }
        }
    }
    fm_flow_plan_destroy(fp);
    const long base = fi_live_total();
    static const int create_faults[] = {FI_CREATE_QUEUE, FI_CREATE_KERNEL, FI_CREATE_BUFFER};
    for (size_t fi = 0; fi < sizeof create_faults / sizeof create_faults[0]; ++fi) {
        const int f = create_faults[fi];
        for (long n = 1; n < 1000; ++n) {
            fm_flow_plan *q = (fm_flow_plan *)0x1;
            fi_arm(f, n, fault_code(f));
            fm_status s = fm_flow_plan_create(ctx, w, h, &o, &q);
            const int fired = !fi_pending(f);
            fi_disarm_all();
            if (!fired) {
                fm_flow_plan_destroy(q);
                break;
            }
            ++sweeps;
            if (s != expected_status(f) || q != NULL) {
                fprintf(stderr, "fm_flow_plan_create: fault %s #%ld gave %d, *out %p\n",
                        fi_names[f], n, (int)s, (void *)q);
                ++fm_test_failures;
            }
            CHECK(fi_live_total() == base);
        }
    }
    free(f0);
    free(f1);
    free(ref);
    free(got);
}

/* a context destroyed before its plan and flow plan: they keep it alive
 * through every fault, and the last of them frees it */
static void sweep_context_first(const fm_camera *cam, const float *flows3, const uint8_t *mask,
                                const fm_motion *want)
{
    const long base = fi_live_total();
    fm_context *c = NULL;
    CHECK_OK(fm_context_create(NULL, &c));
    fm_plan *p = NULL;
    fm_flow_plan *fp = NULL;
    fm_hs_options o;
    fm_hs_options_init(&o);
    o.levels = 2;
    o.iterations = 5;
    CHECK_OK(fm_plan_create(c, 64, 48, cam, NULL, &p));
    CHECK_OK(fm_flow_plan_create(c, 40, 32, &o, &fp));
    if (!p || !fp)
        return;
    /* plan creation failing half-way releases the reference it took */
    for (long n = 1; n < 64; ++n) {
        fm_plan *q = (fm_plan *)0x1;
        fi_arm(FI_CREATE_BUFFER, n, fault_code(FI_CREATE_BUFFER));
        fm_status s = fm_plan_create(c, 64, 48, cam, NULL, &q);
        const int fired = !fi_pending(FI_CREATE_BUFFER);
        fi_disarm_all();
        if (!fired) {
            fm_plan_destroy(q);
            break;
        }
        ++sweeps;
        CHECK(s == FM_ERR_OUT_OF_MEMORY && q == NULL);
    }
    /* each call once without faults first: a plan makes some buffers on
     * first use (the robust ones, also used by the subspace methods' pixel
     * check); nothing is made after that */
    {
        static result warm;
        call w0 = {p, 64, 48, flows3, flows3, mask, FM_METHOD_BH_GENERAL, 0};
        for (int k = 0; k < 6; ++k) {
            w0.kind = k;
            CHECK_OK(run(&w0, &warm));
        }
    }
    const long with = fi_live_total();
    fm_context_destroy(c); /* the caller's reference: the OpenCL objects stay */
    CHECK(fi_live[FI_CONTEXT] > 0 && fi_live[FI_PROGRAM] > 0 && fi_live_total() == with);
    fm_motion m;
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_GENERAL, flows3, NULL, &m));
    CHECK(memcmp(&m, want, sizeof m) == 0);
    call cl = {p, 64, 48, flows3, flows3, mask, FM_METHOD_BH_GENERAL, 0};
    const int kinds[] = {0, 1, 3, 4, 5};
    for (size_t k = 0; k < sizeof kinds / sizeof kinds[0]; ++k) {
        cl.kind = kinds[k];
        cl.mask = cl.kind == 1 ? NULL : mask;
        sweep_call(&cl);
    }
    CHECK(fi_live_total() == with);
    fm_plan_destroy(p); /* the flow plan still holds the context */
    CHECK(fi_live[FI_CONTEXT] > 0 && fi_live[FI_PROGRAM] > 0);
    float *f0 = malloc(sizeof(float) * 40 * 32), *f1 = malloc(sizeof(float) * 40 * 32);
    float *out = malloc(sizeof(float) * 2 * 40 * 32);
    for (int i = 0; i < 40 * 32; ++i) {
        f0[i] = (float)(100 + 50 * sin(0.3 * (i % 40)) * cos(0.25 * (i / 40)));
        f1[i] = (float)(100 + 50 * sin(0.3 * (i % 40 - 1)) * cos(0.25 * (i / 40)));
    }
    for (long n = 1; n < 100000; ++n) {
        fi_arm(FI_ENQUEUE_KERNEL, n, fault_code(FI_ENQUEUE_KERNEL));
        fm_status s = fm_flow_plan_run(fp, f0, f1, out);
        const int fired = !fi_pending(FI_ENQUEUE_KERNEL);
        fi_disarm_all();
        if (!fired)
            break;
        ++sweeps;
        CHECK(s == FM_ERR_OUT_OF_MEMORY);
    }
    CHECK_OK(fm_flow_plan_run(fp, f0, f1, out));
    fm_flow_plan_destroy(fp); /* the last reference */
    CHECK(fi_live_total() == base);
    free(f0);
    free(f1);
    free(out);
}

int main(void)
{
    const int w = 64, h = 48;
    const fm_camera cam = {70, 72, 31.5, 24.0};
    const double T[3] = {0.3, -0.2, 0.93}, om[3] = {0.002, -0.001, 0.003};
    float *flows3 = malloc(sizeof(float) * 6 * w * h);
    for (int i = 0; i < 3; ++i)
        fm_test_flow(w, h, &cam, T, om, 2 + i, 8, flows3 + (size_t)i * 2 * w * h);
    uint8_t *mask = malloc((size_t)w * h);
    for (int i = 0; i < w * h; ++i) /* a 12 x 10 hole; the subspace patches elsewhere */
        mask[i] = (uint8_t)!(i % w >= 20 && i % w < 32 && i / w >= 10 && i / w < 20);

    const long live0 = fi_live_total();
    fm_context *ctx = fm_test_context();
    fm_plan *plan = NULL;
    CHECK_OK(fm_plan_create(ctx, w, h, &cam, NULL, &plan));
    if (!plan)
        return fm_test_finish("test_faults");
    fm_motion want;
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_BH_GENERAL, flows3, NULL, &want));

    /* the robust buffers exist before the sweeps (first use: K3, see the header) */
    fm_motion tmp;
    CHECK_OK(fm_plan_estimate_robust(plan, FM_METHOD_BH_GENERAL, flows3, NULL, FM_ROBUST_HUBER,
                                     &tmp, NULL));
    call c = {plan, w, h, flows3, flows3, mask, FM_METHOD_BH_TRANSLATION, 0};
    for (size_t i = 0; i < NALL; ++i) {
        c.method = all_methods[i];
        c.kind = 0;
        sweep_call(&c);
    }
    c.mask = NULL;
    const fm_method batch_methods[] = {FM_METHOD_BH_GENERAL, FM_METHOD_SUBSPACE_BIASED};
    for (size_t i = 0; i < 2; ++i) {
        c.method = batch_methods[i];
        c.kind = 1;
        sweep_call(&c);
    }
    c.mask = mask;
    const fm_method robust_methods[] = {FM_METHOD_BH_GENERAL, FM_METHOD_SUBSPACE_WHITENED};
    for (size_t i = 0; i < 2; ++i) {
        c.method = robust_methods[i];
        c.kind = 2;
        sweep_call(&c);
    }
    for (int k = 3; k <= 5; ++k) {
        c.kind = k;
        c.method = FM_METHOD_SUBSPACE_WHITENED;
        sweep_call(&c);
    }
    printf("test_faults: %ld faults injected into calls on one plan\n", sweeps);
    injected_total = sweeps;
    sweep_plan_create(ctx, &cam, flows3, &want);
    sweep_flow_plan(ctx);
    sweep_context_first(&cam, flows3, mask, &want);
    fm_plan_destroy(plan);
    fm_context_destroy(ctx);
    sweep_context_create(&cam, flows3, &want);
    CHECK(fi_live_total() == live0);
    printf("test_faults: %ld faults injected in all; OpenCL objects left: %ld\n", sweeps,
           fi_live_total() - live0);
    free(flows3);
    free(mask);
    return fm_test_finish("test_faults");
}
