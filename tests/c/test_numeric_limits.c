/* test_numeric_limits.c - issue 10, sections 7 and 8, at the C API:
 *  - cameras the float32 kernels cannot represent are refused at plan
 *    creation, naming the camera and the range (FM_CAMERA_*), at both edges;
 *  - the general-motion search finds the best minimum with the principal
 *    point far outside the image (the case that came back 171 degrees off,
 *    flagged converged);
 *  - fm_plan_depth refuses a T whose length it cannot normalise and an Omega
 *    whose rotational flow no field can have (they gave 0 or NaN everywhere);
 *  - a field smaller than the default mask gets a message naming the field
 *    and the mask_size that fits. */
#include "test_util.h"

#define W 64
#define H 48

static void check_message(const char *want)
{
    if (!strstr(fm_last_error(), want)) {
        fprintf(stderr, "message \"%s\"\n  lacks \"%s\"\n", fm_last_error(), want);
        ++fm_test_failures;
    }
}

static void test_camera_range(fm_context *ctx)
{
    const double cx = 31.5, cy = 23.5;
    const double fx_widest = (W - 1 - cx) / FM_CAMERA_MAX_NORMALISED;
    const double fx_narrowest = hypot(W - 1 - cx, H - 1 - cy) / tan(FM_CAMERA_MIN_SPREAD_RAD);
    const struct {
        double fx;
        int ok;
        const char *what;
    } cases[] = {
        {1e-6, 0, "normalised coordinates"}, {fx_widest * (1 - 1e-9), 0, "up to 1024"},
        {fx_widest, 1, NULL},                {55.4, 1, NULL},
        {fx_narrowest * (1 - 1e-9), 1, NULL}, {fx_narrowest * (1 + 1e-9), 0, "0.000976562 rad"},
        {1e6, 0, "spans viewing directions"}, {1e30, 0, "spans viewing directions"},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; ++i) {
        fm_camera cam = {cases[i].fx, cases[i].fx, cx, cy};
        fm_plan *plan = NULL;
        if (cases[i].ok) {
            CHECK_OK(fm_plan_create(ctx, W, H, &cam, NULL, &plan));
        } else {
            CHECK_STATUS(fm_plan_create(ctx, W, H, &cam, NULL, &plan), FM_ERR_INVALID_ARGUMENT);
            CHECK(plan == NULL);
            check_message("camera fx=");
            check_message(cases[i].what);
        }
        fm_plan_destroy(plan);
    }
    /* the principal point far outside the image: per axis */
    fm_plan *plan = NULL;
    CHECK_STATUS(fm_plan_create(ctx, W, H, &(fm_camera){0.4, 50, 500, cy}, NULL, &plan),
                 FM_ERR_INVALID_ARGUMENT);
    check_message("|x| = 1.25e+03");
}

static void test_far_principal_point(fm_context *ctx)
{
    /* 64 x 48, fx 55.4, cx 500 and 600: T = (-0.1, 1, 0.02) came back
     * 171-174 degrees off before the multi-start search */
    const double cxs[] = {500, 600};
    for (int i = 0; i < 2; ++i) {
        const fm_camera cam = {55.4, 55.4, cxs[i], 23.5};
        fm_plan *plan;
        CHECK_OK(fm_plan_create(ctx, W, H, &cam, NULL, &plan));
        float *flow = malloc(sizeof(float) * 2 * W * H);
        double T[3] = {-0.1, 1.0, 0.02};
        fm_test_unit(T);
        const double om[3] = {0.002, -0.001, 0.003};
        fm_test_flow(W, H, &cam, T, om, 2, 10, flow);
        const fm_method ms[] = {FM_METHOD_BH_GENERAL, FM_METHOD_BH_ML2,
                                FM_METHOD_SUBSPACE_OPTIMIZED};
        for (int k = 0; k < 3; ++k) {
            fm_motion m;
            CHECK_OK(fm_plan_estimate(plan, ms[k], flow, NULL, &m));
            const double err = fm_test_angle(m.T, T) * 180 / 3.14159265358979323846;
            printf("cx %g %-20s T error %.3g deg\n", cxs[i], fm_method_name(ms[k]), err);
            CHECK(err < 0.1); /* the wrong minima were >= 10 degrees away */
        }
        free(flow);
        fm_plan_destroy(plan);
    }
}

static void test_depth_limits(fm_context *ctx)
{
    const fm_camera cam = {55.4, 55.4, 31.5, 23.5};
    fm_plan *plan;
    CHECK_OK(fm_plan_create(ctx, W, H, &cam, NULL, &plan));
    float *flow = malloc(sizeof(float) * 2 * W * H), *z = malloc(sizeof(float) * W * H);
    double T[3] = {0.3, -0.2, 0.9};
    fm_test_unit(T);
    const double om[3] = {0.002, -0.001, 0.003};
    fm_test_flow(W, H, &cam, T, om, 2, 10, flow);
    fm_motion m;
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_BH_ML2, flow, NULL, &m));
    CHECK_OK(fm_plan_depth(plan, flow, NULL, &m, z));
    fm_motion bad = m;
    for (int i = 0; i < 3; ++i)
        bad.T[i] = 1e200;
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, &bad, z), FM_ERR_INVALID_ARGUMENT);
    check_message("|T| = inf");
    for (int i = 0; i < 3; ++i)
        bad.T[i] = 1e-200;
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, &bad, z), FM_ERR_INVALID_ARGUMENT);
    check_message("|T| = 0");
    bad = m;
    bad.omega[0] = 1e39;
    CHECK_STATUS(fm_plan_depth(plan, flow, NULL, &bad, z), FM_ERR_INVALID_ARGUMENT);
    check_message("Omega = (1e+39");
    fm_motion g;
    CHECK_STATUS(fm_plan_rotation_given(plan, flow, NULL, (double[3]){1e200, 1e200, 1e200}, &g),
                 FM_ERR_INVALID_ARGUMENT);
    check_message("|T| = inf");
    free(flow);
    free(z);
    fm_plan_destroy(plan);
}

static void test_small_field_message(fm_context *ctx)
{
    const fm_camera cam = {55.4, 55.4, 31.5, 2};
    fm_plan *plan = NULL;
    CHECK_STATUS(fm_plan_create(ctx, 64, 5, &cam, NULL, &plan), FM_ERR_INVALID_ARGUMENT);
    check_message("the 64 x 5 field is too small for the subspace constraints with the default "
                  "7 x 7 mask");
    check_message("set option mask_size to an odd value from 3 to 5");
    CHECK(strstr(fm_last_error(), "larger than") == NULL);
    fm_options o;
    fm_options_init(&o);
    o.mask_size = 5;
    CHECK_OK(fm_plan_create(ctx, 64, 5, &cam, &o, &plan));
    fm_plan_destroy(plan);
}

int main(void)
{
    fm_context *ctx = fm_test_context();
    test_camera_range(ctx);
    test_far_principal_point(ctx);
    test_depth_limits(ctx);
    test_small_field_message(ctx);
    fm_context_destroy(ctx);
    return fm_test_finish("test_numeric_limits");
}
