/* test_bad_input.c - every bad input gets a status and a message, never a
 * crash: NULL pointers, sizes, cameras, options, invalid or zero flow. */
#include "test_util.h"

int main(void)
{
    fm_context *ctx = fm_test_context();
    const fm_camera cam = {100, 110, 15.5, 11.5};
    fm_plan *plan = NULL;
    const int w = 32, h = 24;
    float *flow = calloc((size_t)w * h * 2, sizeof(float));
    uint8_t *mask = calloc((size_t)w * h, 1);
    fm_motion m;
    fm_moments mo;
    float *depth = malloc(sizeof(float) * w * h);

    /* NULL pointers */
    CHECK_STATUS(fm_context_create(NULL, NULL), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_create(NULL, w, h, &cam, NULL, &plan), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_create(ctx, w, h, NULL, NULL, &plan), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_create(ctx, w, h, &cam, NULL, NULL), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_list_devices(NULL, 10), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_method_from_name(NULL, NULL), FM_ERR_NULL_ARGUMENT);

    /* sizes */
    CHECK_STATUS(fm_plan_create(ctx, 2, h, &cam, NULL, &plan), FM_ERR_INVALID_ARGUMENT);
    CHECK(plan == NULL);
    CHECK(strstr(fm_last_error(), "width=2") != NULL);
    CHECK_STATUS(fm_plan_create(ctx, w, 0, &cam, NULL, &plan), FM_ERR_INVALID_ARGUMENT);
    CHECK_STATUS(fm_plan_create(ctx, -5, h, &cam, NULL, &plan), FM_ERR_INVALID_ARGUMENT);
    CHECK_STATUS(fm_plan_create(ctx, 1 << 16, 1 << 16, &cam, NULL, &plan),
                 FM_ERR_INVALID_ARGUMENT);

    /* 2^31 pixels: one more than a cl_int counts (issue 10) */
    CHECK_STATUS(fm_plan_create(ctx, 1 << 16, 1 << 15, &cam, NULL, &plan),
                 FM_ERR_INVALID_ARGUMENT);
    CHECK(plan == NULL && strstr(fm_last_error(), "2^31 - 1") != NULL);

    /* more than the device can allocate (2^31 - 2^15 pixels: a 16 GiB flow
     * buffer; PoCL's largest allocation here is 8 GiB) */
    CHECK_STATUS(fm_plan_create(ctx, (1 << 16) - 1, 1 << 15, &cam, NULL, &plan),
                 FM_ERR_OUT_OF_MEMORY);
    CHECK(plan == NULL);
    CHECK(strstr(fm_last_error(), "exceed") != NULL);

    /* cameras */
    const fm_camera bad[] = {{0, 100, 1, 1}, {-3, 100, 1, 1}, {100, NAN, 1, 1},
                             {INFINITY, 100, 1, 1}, {100, 100, NAN, 1}, {100, 100, 1, -INFINITY}};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; ++i)
        CHECK_STATUS(fm_plan_create(ctx, w, h, &bad[i], NULL, &plan), FM_ERR_INVALID_ARGUMENT);

    /* options must come from fm_options_init */
    fm_options o;
    memset(&o, 0, sizeof o);
    CHECK_STATUS(fm_plan_create(ctx, w, h, &cam, &o, &plan), FM_ERR_INVALID_ARGUMENT);
    fm_options_init(&o);
    CHECK_OK(fm_plan_create(ctx, w, h, &cam, &o, &plan));

    /* NULL arrays at execute time */
    CHECK_STATUS(fm_plan_estimate(NULL, FM_METHOD_BH_TRANSLATION, flow, NULL, &m),
                 FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, NULL, NULL, &m),
                 FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, flow, NULL, NULL),
                 FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_estimate(plan, (fm_method)99, flow, NULL, &m), FM_ERR_UNKNOWN_METHOD);
    CHECK_STATUS(fm_plan_moments(plan, flow, NULL, NULL), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, NULL, depth), FM_ERR_NULL_ARGUMENT);
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, &m, NULL), FM_ERR_NULL_ARGUMENT);

    /* zero flow everywhere: degenerate for translation, and a clean zero
     * rotation (zero flow is a valid pure rotation of rate 0) */
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, flow, NULL, &m),
                 FM_ERR_DEGENERATE);
    CHECK(strstr(fm_last_error(), "zero") != NULL);
    CHECK(m.n_valid == w * h);
    CHECK(m.T[0] == 0 && m.T[1] == 0 && m.T[2] == 0);
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_BH_ROTATION, flow, NULL, &m));
    CHECK(m.omega[0] == 0 && m.omega[1] == 0 && m.omega[2] == 0);

    /* every pixel masked out */
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, flow, mask, &m),
                 FM_ERR_NO_VALID_PIXELS);
    CHECK(m.n_valid == 0);
    /* every pixel NaN / Inf / unknown marker */
    for (int i = 0; i < w * h; ++i) {
        flow[2 * i] = (i % 3 == 0) ? NAN : (i % 3 == 1) ? INFINITY : 1.5f;
        flow[2 * i + 1] = (i % 3 == 2) ? 1e10f : 0.5f;
    }
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_ROTATION, flow, NULL, &m),
                 FM_ERR_NO_VALID_PIXELS);
    CHECK_OK(fm_plan_moments(plan, flow, NULL, &mo));
    CHECK(mo.n_valid == 0);

    /* a single valid pixel: translation is not determined */
    memset(mask, 0, (size_t)w * h);
    for (int i = 0; i < w * h; ++i)
        flow[2 * i] = 1.0f, flow[2 * i + 1] = 0.5f;
    mask[5 * w + 7] = 1;
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, flow, mask, &m),
                 FM_ERR_DEGENERATE);
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_BH_ROTATION, flow, mask, &m),
                 FM_ERR_DEGENERATE);

    /* depth needs a translation */
    memset(&m, 0, sizeof m);
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, &m, depth), FM_ERR_INVALID_ARGUMENT);
    m.T[2] = NAN;
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, &m, depth), FM_ERR_INVALID_ARGUMENT);

    /* a failed call leaves the plan usable */
    fm_test_flow(w, h, &cam, (double[3]){0, 0, 1}, (double[3]){0, 0, 0}, 1, 3, flow);
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, flow, NULL, &m));
    CHECK(fabs(m.T[2] - 1) < 1e-6);

    fm_plan_destroy(plan);
    fm_context_destroy(ctx);
    free(flow);
    free(mask);
    free(depth);
    return fm_test_finish("test_bad_input");
}
