/* test_auto.c - FM_METHOD_AUTO: the model it chooses and the motion it
 * recovers from noise-free fields of every model (to the float32 rounding of
 * the flow), no motion as a success, its name, its robust entry point, its
 * batch form, and the robust translation and rotation methods. */
#include "test_util.h"

static int w = 96, h = 72;
static const fm_camera cam = {110, 110, 47.5, 35.5}; /* ~47 degrees */

static void check_motion(const char *what, const fm_motion *m, fm_model model, const double T[3],
                         const double om[3])
{
    if (m->model != model)
        fprintf(stderr, "%s: model %s, expected %s\n", what, fm_model_name(m->model),
                fm_model_name(model));
    CHECK(m->model == model);
    CHECK(m->method == FM_METHOD_AUTO);
    const int has_t = model == FM_MODEL_TRANSLATION || model == FM_MODEL_GENERAL;
    const int has_w = model == FM_MODEL_ROTATION || model == FM_MODEL_GENERAL;
    CHECK(!!(m->flags & FM_FLAG_HAS_T) == has_t);
    CHECK(!!(m->flags & FM_FLAG_HAS_OMEGA) == has_w);
    if (has_t) {
        /* noise-free: the float32 rounding of the flow, ~1e-7 relative, moves
         * T by far less than 1e-5 rad */
        const double a = fm_test_angle(m->T, T);
        if (!(a < 1e-5))
            fprintf(stderr, "%s: T off by %.3g rad\n", what, a);
        CHECK(a < 1e-5);
        CHECK(m->T[0] * T[0] + m->T[1] * T[1] + m->T[2] * T[2] > 0); /* positive depth */
    } else {
        CHECK(m->T[0] == 0 && m->T[1] == 0 && m->T[2] == 0);
    }
    for (int k = 0; k < 3; ++k) {
        const double want = has_w ? om[k] : 0;
        if (!(fabs(m->omega[k] - want) < 1e-7))
            fprintf(stderr, "%s: omega[%d] = %.10g, expected %.10g\n", what, k, m->omega[k],
                    want);
        CHECK(fabs(m->omega[k] - want) < 1e-7);
    }
}

int main(void)
{
    fm_context *ctx = fm_test_context();
    fm_plan *plan = NULL;
    CHECK_OK(fm_plan_create(ctx, w, h, &cam, NULL, &plan));
    float *flow = malloc(sizeof(float) * 2 * w * h);
    float *weights = malloc(sizeof(float) * w * h);
    fm_motion m;

    /* the name and id */
    fm_method id;
    CHECK_OK(fm_method_from_name("auto", &id));
    CHECK(id == FM_METHOD_AUTO && id == 20);
    CHECK(strcmp(fm_method_name(FM_METHOD_AUTO), "auto") == 0);

    /* noise-free fields of each model */
    double T[3] = {0.3, -0.2, 0.9}, om[3] = {0.004, -0.003, 0.006};
    const double zero[3] = {0, 0, 0};
    fm_test_unit(T);
    fm_test_flow(w, h, &cam, T, om, 2, 10, flow);
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_AUTO, flow, NULL, &m));
    check_motion("general", &m, FM_MODEL_GENERAL, T, om);
    CHECK(m.kappa >= 1);

    double Tl[3] = {1, 0.2, 0.1}; /* lateral: far from the optical axis */
    fm_test_unit(Tl);
    fm_test_flow(w, h, &cam, Tl, zero, 2, 10, flow);
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_AUTO, flow, NULL, &m));
    check_motion("translation", &m, FM_MODEL_TRANSLATION, Tl, zero);

    fm_test_flow(w, h, &cam, zero, om, 2, 10, flow);
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_AUTO, flow, NULL, &m));
    check_motion("rotation", &m, FM_MODEL_ROTATION, zero, om);

    /* no motion: "none", a success with no flag (no T, no "converged") */
    memset(flow, 0, sizeof(float) * 2 * w * h);
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_AUTO, flow, NULL, &m));
    check_motion("zero flow", &m, FM_MODEL_NONE, zero, zero);
    CHECK(m.flags == 0 && m.n_alternatives == 0 && m.n_valid == w * h);
    CHECK_OK(fm_plan_estimate_robust(plan, FM_METHOD_AUTO, flow, NULL, FM_ROBUST_TUKEY, &m,
                                     weights));
    CHECK(m.model == FM_MODEL_NONE && weights[0] == 1.f);
    /* below 1e-6 px rms is no motion too */
    for (int i = 0; i < 2 * w * h; ++i)
        flow[i] = (i % 3) ? 1e-7f : -1e-7f;
    CHECK_OK(fm_plan_estimate(plan, FM_METHOD_AUTO, flow, NULL, &m));
    CHECK(m.model == FM_MODEL_NONE && m.flags == 0);

    /* every pixel invalid: an error, not "none" */
    for (int i = 0; i < 2 * w * h; ++i)
        flow[i] = NAN;
    CHECK_STATUS(fm_plan_estimate(plan, FM_METHOD_AUTO, flow, NULL, &m), FM_ERR_NO_VALID_PIXELS);
    CHECK(m.model == FM_MODEL_NONE && m.flags == 0);

    /* the robust entry point: Tukey or none, with weights; other losses refused */
    fm_test_flow(w, h, &cam, T, om, 2, 10, flow);
    CHECK_OK(fm_plan_estimate_robust(plan, FM_METHOD_AUTO, flow, NULL, FM_ROBUST_NONE, &m,
                                     weights));
    check_motion("robust entry", &m, FM_MODEL_GENERAL, T, om);
    int in_range = 1;
    for (int i = 0; i < w * h; ++i)
        in_range &= weights[i] >= 0 && weights[i] <= 1;
    CHECK(in_range);
    CHECK_STATUS(fm_plan_estimate_robust(plan, FM_METHOD_AUTO, flow, NULL, FM_ROBUST_CAUCHY, &m,
                                         NULL), FM_ERR_INVALID_ARGUMENT);
    CHECK(strstr(fm_last_error(), "auto") != NULL);

    /* batches: the same result field by field */
    float *two = malloc(sizeof(float) * 4 * w * h);
    fm_test_flow(w, h, &cam, Tl, zero, 2, 10, two);
    fm_test_flow(w, h, &cam, T, om, 2, 10, two + 2 * w * h);
    fm_motion pair[2];
    size_t done = 0;
    CHECK_OK(fm_plan_estimate_batch(plan, FM_METHOD_AUTO, two, 2, 0, NULL, 0, pair, &done));
    CHECK(done == 2);
    check_motion("batch 0", &pair[0], FM_MODEL_TRANSLATION, Tl, zero);
    check_motion("batch 1", &pair[1], FM_MODEL_GENERAL, T, om);
    free(two);

    /* robust translation and rotation methods (formerly refused) */
    fm_test_flow(w, h, &cam, Tl, zero, 2, 10, flow);
    const fm_method tmethods[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_BH_TRANSLATION_WZ,
                                  FM_METHOD_BH_TRANSLATION_UV, FM_METHOD_BH_LAGRANGE};
    const fm_robust losses[] = {FM_ROBUST_CAUCHY, FM_ROBUST_HUBER, FM_ROBUST_TUKEY};
    for (size_t i = 0; i < 4; ++i)
        for (size_t l = 0; l < 3; ++l) {
            CHECK_OK(fm_plan_estimate_robust(plan, tmethods[i], flow, NULL, losses[l], &m,
                                             weights));
            CHECK(m.model == FM_MODEL_TRANSLATION && m.method == tmethods[i]);
            const double a = fm_test_angle(m.T, Tl);
            if (!(a < 1e-4))
                fprintf(stderr, "robust %s loss %d: T off by %.3g rad\n",
                        fm_method_name(tmethods[i]), (int)losses[l], a);
            CHECK(a < 1e-4);
        }
    fm_test_flow(w, h, &cam, zero, om, 2, 10, flow);
    for (size_t l = 0; l < 3; ++l) {
        CHECK_OK(fm_plan_estimate_robust(plan, FM_METHOD_BH_ROTATION, flow, NULL, losses[l], &m,
                                         weights));
        CHECK(m.model == FM_MODEL_ROTATION);
        for (int k = 0; k < 3; ++k)
            CHECK(fabs(m.omega[k] - om[k]) < 1e-7);
    }

    free(flow);
    free(weights);
    fm_plan_destroy(plan);
    fm_context_destroy(ctx);
    return fm_test_finish("test_auto");
}
