/* test_overflow.c - sizes computed from caller input (issue 10, section 3).
 *
 * fm_plan_estimate_batch with stride 2^62 + k floats: (count - 1) * stride
 * * 4 bytes wraps past 2^64, so with k = 0 field 1 was field 0 again (FM_OK,
 * a wrong answer) and with k > 0 it was read from k floats past field 0's
 * start (out of bounds, SIGSEGV for large k). Every such block is refused
 * before any address in it is formed. Each case runs in a child process
 * (subprocess.h): before the fix a case crashed or returned FM_OK. The
 * parent makes no OpenCL call (a child of it could not: flowmotion.h, FORK).
 *
 * Also: a large but valid stride is not an error (the chunks of one launch
 * are cut to the device's largest allocation), the 2^31 - 1 pixel limits,
 * and fm_list_devices into buffers of every small size. */
#define _DEFAULT_SOURCE /* MAP_ANONYMOUS, MAP_NORESERVE */
#include "test_util.h"
#include "subprocess.h"

#include <stdint.h>
#include <sys/mman.h>

static const int W = 16, H = 12;
static const fm_camera CAM = {20, 20, 7.5, 5.5};

static fm_plan *make_plan(fm_context **ctx)
{
    *ctx = fm_test_context();
    fm_plan *p = NULL;
    CHECK_OK(fm_plan_create(*ctx, W, H, &CAM, NULL, &p));
    if (!p)
        exit(1);
    return p;
}

/* a field of rigid motion, seeded by i */
static void field(int i, float *f)
{
    const double T[3] = {0.1 * i - 0.2, 0.05 * i, 1.0}, om[3] = {0, 0, 0};
    fm_test_rng = 0x1234567ull + (uint64_t)i;
    fm_test_flow(W, H, &CAM, T, om, 2, 6, f);
}

/* stride 2^62 + k: refused, nothing written, *done 0 */
static int case_stride(void *arg)
{
    const size_t k = *(const size_t *)arg;
    fm_context *ctx;
    fm_plan *p = make_plan(&ctx);
    const size_t nf = (size_t)W * H * 2;
    float *flows = malloc(sizeof(float) * 2 * nf);
    field(0, flows);
    field(1, flows + nf);
    fm_motion out[2];
    memset(out, 0x5A, sizeof out);
    size_t done = 99;
    const fm_method methods[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_SUBSPACE_BIASED};
    for (int m = 0; m < 2; ++m) {
        CHECK_STATUS(fm_plan_estimate_batch(p, methods[m], flows, 2, ((size_t)1 << 62) + k,
                                            NULL, 0, out, &done),
                     FM_ERR_INVALID_ARGUMENT);
        CHECK(done == 0);
        CHECK(strstr(fm_last_error(), "stride") != NULL);
        CHECK(strstr(fm_last_error(), "cannot be in memory") != NULL);
    }
    /* and strides so large that (count - 1) * stride itself wraps */
    CHECK_STATUS(fm_plan_estimate_batch(p, FM_METHOD_BH_TRANSLATION, flows, 3,
                                        SIZE_MAX / 2 + 1 + k, NULL, 0, out, &done),
                 FM_ERR_INVALID_ARGUMENT);
    CHECK_STATUS(fm_plan_estimate_batch(p, FM_METHOD_BH_TRANSLATION, flows, 2, SIZE_MAX - k,
                                        NULL, 0, out, &done),
                 FM_ERR_INVALID_ARGUMENT);
    const unsigned char *b = (const unsigned char *)out;
    for (size_t i = 0; i < sizeof out; ++i)
        CHECK(b[i] == 0x5A);
    /* one field: the stride is never used, any value is fine */
    CHECK_OK(fm_plan_estimate_batch(p, FM_METHOD_BH_TRANSLATION, flows, 1, ((size_t)1 << 62) + k,
                                    NULL, 0, out, &done));
    CHECK(done == 1);
    fm_motion one;
    CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_TRANSLATION, flows, NULL, &one));
    CHECK(memcmp(&one, &out[0], sizeof one) == 0);
    fm_plan_destroy(p);
    fm_context_destroy(ctx);
    free(flows);
    return fm_test_failures != 0;
}

/* mask strides, result arrays and contiguous blocks whose size wraps */
static int case_masks_and_counts(void *arg)
{
    (void)arg;
    fm_context *ctx;
    fm_plan *p = make_plan(&ctx);
    const size_t nf = (size_t)W * H * 2, nm = (size_t)W * H;
    float *flows = malloc(sizeof(float) * 2 * nf);
    uint8_t *masks = malloc(2 * nm);
    field(0, flows);
    field(1, flows + nf);
    memset(masks, 1, 2 * nm);
    fm_motion out[2];
    size_t done = 99;
    for (size_t k = 0; k < 3; ++k) {
        CHECK_STATUS(fm_plan_estimate_batch(p, FM_METHOD_BH_GENERAL, flows, 2, 0, masks,
                                            ((size_t)1 << 63) + k, out, &done),
                     FM_ERR_INVALID_ARGUMENT);
        CHECK(done == 0 && strstr(fm_last_error(), "mask stride") != NULL);
    }
    /* contiguous (stride 0) with a count whose block wraps */
    CHECK_STATUS(fm_plan_estimate_batch(p, FM_METHOD_BH_TRANSLATION, flows, SIZE_MAX / 8, 0,
                                        NULL, 0, out, &done),
                 FM_ERR_INVALID_ARGUMENT);
    CHECK(done == 0);
    /* a flow block that could exist, but not count results: 2^56 fields of
     * 3 x 3 take 72 * 2^56 < 2^63 bytes, their fm_motion results (more than
     * 128 bytes each) more */
    fm_plan *tiny = NULL;
    fm_options o;
    fm_options_init(&o);
    o.mask_size = 3;
    CHECK_OK(fm_plan_create(ctx, 3, 3, &CAM, &o, &tiny));
    CHECK(sizeof(fm_motion) > 128);
    CHECK_STATUS(fm_plan_estimate_batch(tiny, FM_METHOD_BH_TRANSLATION, flows,
                                        (size_t)1 << 56, 0, NULL, 0, out, &done),
                 FM_ERR_INVALID_ARGUMENT);
    CHECK(done == 0 && strstr(fm_last_error(), "results") != NULL);
    fm_plan_destroy(tiny);
    /* the honest batch still works */
    CHECK_OK(fm_plan_estimate_batch(p, FM_METHOD_BH_GENERAL, flows, 2, 0, masks, 0, out, &done));
    CHECK(done == 2);
    fm_plan_destroy(p);
    fm_context_destroy(ctx);
    free(flows);
    free(masks);
    return fm_test_failures != 0;
}

/* Fields 2^30 floats (4 GiB) apart in a reserved, mostly untouched mapping:
 * three fields span 8 GiB + one field, more than PoCL's largest allocation
 * here; the batch is cut into launches that fit, and agrees with single
 * estimates. (Before: CL_INVALID_BUFFER_SIZE, FM_ERR_OPENCL.) */
static int case_large_stride(void *arg)
{
    (void)arg;
    const size_t stride = (size_t)1 << 30, nf = (size_t)W * H * 2;
    const size_t bytes = (2 * stride + nf) * sizeof(float);
    float *base = mmap(NULL, bytes, PROT_READ | PROT_WRITE,
                       MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    if (base == MAP_FAILED) {
        printf("test_overflow: large stride skipped (no %zu-byte mapping)\n", bytes);
        return 0;
    }
    for (int i = 0; i < 3; ++i)
        field(i, base + (size_t)i * stride);
    fm_context *ctx;
    fm_plan *p = make_plan(&ctx);
    fm_motion out[3], one;
    size_t done = 0;
    CHECK_OK(fm_plan_estimate_batch(p, FM_METHOD_BH_TRANSLATION, base, 3, stride, NULL, 0, out,
                                    &done));
    CHECK(done == 3);
    for (int i = 0; i < 3; ++i) {
        CHECK_OK(fm_plan_estimate(p, FM_METHOD_BH_TRANSLATION, base + (size_t)i * stride, NULL,
                                  &one));
        CHECK(memcmp(&one, &out[i], sizeof one) == 0);
    }
    fm_plan_destroy(p);
    fm_context_destroy(ctx);
    munmap(base, bytes);
    return fm_test_failures != 0;
}

/* plan sizes at the 2^31 - 1 pixel limit, and fm_list_devices' buffer */
static int case_sizes(void *arg)
{
    (void)arg;
    fm_context *ctx = fm_test_context();
    fm_plan *p = (fm_plan *)1;
    const int32_t sizes[][2] = {{1 << 16, 1 << 15}, {INT32_MAX, 3}, {3, INT32_MAX},
                                {INT32_MAX, INT32_MAX}, {46341, 46341}};
    for (size_t i = 0; i < sizeof sizes / sizeof sizes[0]; ++i) {
        CHECK_STATUS(fm_plan_create(ctx, sizes[i][0], sizes[i][1], &CAM, NULL, &p),
                     FM_ERR_INVALID_ARGUMENT);
        CHECK(p == NULL && strstr(fm_last_error(), "2^31 - 1") != NULL);
        if (sizes[i][0] < 8 || sizes[i][1] < 8)
            continue; /* refused as too small first */
        fm_flow_plan *fp = (fm_flow_plan *)1;
        CHECK_STATUS(fm_flow_plan_create(ctx, sizes[i][0], sizes[i][1], NULL, &fp),
                     FM_ERR_INVALID_ARGUMENT);
        CHECK(fp == NULL && strstr(fm_last_error(), "2^31 - 1") != NULL);
    }
    char full[4096];
    CHECK_OK(fm_list_devices(full, sizeof full));
    const size_t len = strlen(full);
    for (size_t size = 0; size <= len + 2; ++size) {
        char buf[4096 + 64];
        memset(buf, 0x5A, sizeof buf);
        CHECK_OK(fm_list_devices(buf + 32, size));
        for (int i = 0; i < 32; ++i)
            CHECK(buf[i] == 0x5A && buf[32 + size + i] == 0x5A);
        if (size > 0) {
            CHECK(memchr(buf + 32, '\0', size) != NULL);
            CHECK(strncmp(buf + 32, full, size - 1) == 0);
        }
    }
    fm_context_destroy(ctx);
    return fm_test_failures != 0;
}

int main(void)
{
    fm_child_result r;
    const size_t ks[] = {0, 1, 5, (size_t)W * H * 2, 4096};
    char what[64];
    for (size_t i = 0; i < sizeof ks / sizeof ks[0]; ++i) {
        snprintf(what, sizeof what, "batch stride 2^62 + %zu", ks[i]);
        fm_test_child(case_stride, (void *)&ks[i], 120, &r);
        if (!fm_test_child_ok(&r, what))
            ++fm_test_failures;
    }
    fm_test_child(case_masks_and_counts, NULL, 120, &r);
    if (!fm_test_child_ok(&r, "mask strides and counts"))
        ++fm_test_failures;
    fm_test_child(case_large_stride, NULL, 120, &r);
    if (!fm_test_child_ok(&r, "large valid stride"))
        ++fm_test_failures;
    fputs(r.out, stdout);
    fm_test_child(case_sizes, NULL, 120, &r);
    if (!fm_test_child_ok(&r, "sizes"))
        ++fm_test_failures;
    return fm_test_finish("test_overflow");
}
