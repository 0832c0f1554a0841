/* test_covariance.c - every estimate carries a covariance (issue 11 item 2):
 * its layout (symmetric, positive semi-definite, zero rows for what the
 * model does not estimate, tangent basis orthonormal and perpendicular to
 * T), the noise estimate against the noise added, a 95% cone that holds the
 * true T about 95% of the time for bh-ml2 (the full calibration is the
 * Python test_calibration), and an undetermined T reported as such. The
 * numbers themselves are checked against a float64 numpy reference in
 * tests/python/test_covariance.py. */
#include "test_util.h"

#define W 64
#define H 48
#define PI 3.14159265358979323846

static double gauss(void)
{
    const double u1 = fm_test_uniform() + 1e-300, u2 = fm_test_uniform();
    return sqrt(-2 * log(u1)) * cos(2 * PI * u2);
}

static void add_noise(float *flow, size_t n, double sigma)
{
    for (size_t i = 0; i < n; ++i)
        flow[i] += (float)(sigma * gauss());
}

/* cov symmetric, with non-negative 2 x 2 minors on the diagonal blocks; the
 * rows of parameters the model does not estimate are zero */
static void check_layout(const fm_motion *m, const char *what)
{
    int ok = 1;
    for (int i = 0; i < 5; ++i)
        for (int j = 0; j < 5; ++j) {
            ok &= isfinite(m->cov[i * 5 + j]) && m->cov[i * 5 + j] == m->cov[j * 5 + i];
            if (i == j)
                ok &= m->cov[i * 6] >= 0;
            else
                ok &= m->cov[i * 5 + j] * m->cov[i * 5 + j] <=
                      m->cov[i * 6] * m->cov[j * 6] * (1 + 1e-12);
        }
    const int has_t = m->model == FM_MODEL_TRANSLATION || m->model == FM_MODEL_GENERAL;
    const int has_w = m->model == FM_MODEL_ROTATION || m->model == FM_MODEL_GENERAL;
    for (int i = 0; i < 5; ++i)
        for (int j = 0; j < 5; ++j)
            if ((!has_t && (i < 2 || j < 2)) || (!has_w && (i >= 2 || j >= 2)))
                ok &= m->cov[i * 5 + j] == 0;
    if (has_t) {
        const double *e1 = m->tangent, *e2 = m->tangent + 3;
        double d11 = 0, d22 = 0, d12 = 0, t1 = 0, t2 = 0;
        for (int k = 0; k < 3; ++k) {
            d11 += e1[k] * e1[k]; d22 += e2[k] * e2[k]; d12 += e1[k] * e2[k];
            t1 += e1[k] * m->T[k]; t2 += e2[k] * m->T[k];
        }
        ok &= fabs(d11 - 1) < 1e-14 && fabs(d22 - 1) < 1e-14 && fabs(d12) < 1e-14 &&
              fabs(t1) < 1e-14 && fabs(t2) < 1e-14;
        ok &= fabs(m->T_sigma_deg - sqrt(m->cov[0] + m->cov[6]) * 180 / PI) <=
              1e-12 * m->T_sigma_deg;
        ok &= m->T_sigma_deg > 0;
    } else {
        ok &= m->T_sigma_deg == 0;
    }
    ok &= m->kappa >= 1 && m->sigma_px > 0;
    if (!ok)
        fprintf(stderr, "%s: bad covariance layout\n", what);
    CHECK(ok);
}

int main(void)
{
    fm_context *ctx;
    if (fm_context_create(NULL, &ctx) != FM_OK) {
        fprintf(stderr, "no OpenCL device: %s\n", fm_last_error());
        return 77;
    }
    const fm_camera cam = {60.0, 60.0, 31.5, 23.5}; /* ~56 deg wide */
    fm_plan *plan;
    CHECK_OK(fm_plan_create(ctx, W, H, &cam, NULL, &plan));
    static float flow[W * H * 2];
    fm_motion m;
    const double sigma = 0.2; /* pixels */

    /* every method fills its covariance */
    {
        const double Tg[3] = {0.38, -0.1, 0.92}, wg[3] = {0.002, -0.001, 0.003};
        const double Tt[3] = {0.3, 0.2, 0.93}, w0[3] = {0, 0, 0};
        const fm_method ms[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_BH_TRANSLATION_WZ,
                                FM_METHOD_BH_TRANSLATION_UV, FM_METHOD_BH_LAGRANGE,
                                FM_METHOD_BH_ROTATION, FM_METHOD_BH_GENERAL, FM_METHOD_BH_ML2,
                                FM_METHOD_SUBSPACE_BIASED, FM_METHOD_SUBSPACE_DITHERED,
                                FM_METHOD_SUBSPACE_UNBIASED, FM_METHOD_SUBSPACE_WHITENED,
                                FM_METHOD_SUBSPACE_OPTIMIZED};
        for (size_t i = 0; i < sizeof ms / sizeof ms[0]; ++i) {
            const fm_method me = ms[i];
            const int trans = me == FM_METHOD_BH_TRANSLATION || me == FM_METHOD_BH_LAGRANGE ||
                              me == FM_METHOD_BH_TRANSLATION_WZ ||
                              me == FM_METHOD_BH_TRANSLATION_UV;
            if (me == FM_METHOD_BH_ROTATION)
                fm_test_flow(W, H, &cam, w0, wg, 2, 10, flow);
            else
                fm_test_flow(W, H, &cam, trans ? Tt : Tg, trans ? w0 : wg, 2, 10, flow);
            add_noise(flow, sizeof flow / sizeof flow[0], sigma);
            CHECK_OK(fm_plan_estimate(plan, me, flow, NULL, &m));
            check_layout(&m, fm_method_name(me));
            /* the noise estimate: within 10% of the 0.2 px added (biased
             * methods leave some model error in their residual) */
            if (!(fabs(m.sigma_px - sigma) < 0.1 * sigma)) {
                fprintf(stderr, "%s: sigma_px %g for noise %g\n", fm_method_name(me),
                        m.sigma_px, sigma);
                CHECK(0);
            }
        }
    }

    /* bh-ml2: the 95% cone holds the true T in about 95% of 300 trials
     * (binomial sd 1.3%: 90..99% is +-3.8 sd) */
    {
        double T[3] = {0.38, -0.1, 0.92};
        const double w[3] = {0.002, -0.001, 0.003};
        const double n = sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2]);
        for (int k = 0; k < 3; ++k)
            T[k] /= n;
        int hits = 0, trials = 300;
        for (int t = 0; t < trials; ++t) {
            fm_test_flow(W, H, &cam, T, w, 2, 10, flow);
            add_noise(flow, sizeof flow / sizeof flow[0], sigma);
            CHECK_OK(fm_plan_estimate(plan, FM_METHOD_BH_ML2, flow, NULL, &m));
            /* d = the true T in the tangent coordinates of the estimate */
            const double ang = fm_test_angle(m.T, T);
            double d[2] = {0, 0}, dn = 0;
            for (int k = 0; k < 3; ++k) {
                d[0] += m.tangent[k] * T[k];
                d[1] += m.tangent[3 + k] * T[k];
            }
            dn = hypot(d[0], d[1]);
            if (dn > 0) {
                d[0] *= ang / dn;
                d[1] *= ang / dn;
            }
            const double a = m.cov[0], b = m.cov[1], c = m.cov[6], det = a * c - b * b;
            const double q = (c * d[0] * d[0] - 2 * b * d[0] * d[1] + a * d[1] * d[1]) / det;
            hits += q <= 5.991;
        }
        const double frac = (double)hits / trials;
        printf("bh-ml2 95%% cone coverage: %.3f over %d trials\n", frac, trials);
        CHECK(frac >= 0.90 && frac <= 0.99);
    }

    /* a pure rotation: T undetermined, reported so (180 degrees) */
    {
        const double T0[3] = {0, 0, 0}, w[3] = {0.002, -0.001, 0.003};
        fm_test_flow(W, H, &cam, T0, w, 2, 10, flow);
        add_noise(flow, sizeof flow / sizeof flow[0], 0.05);
        for (int me = 0; me < 2; ++me) {
            CHECK_OK(fm_plan_estimate(plan, me ? FM_METHOD_BH_ML2 : FM_METHOD_BH_GENERAL, flow,
                                      NULL, &m));
            CHECK(m.flags & FM_FLAG_WEAK_TRANSLATION);
            CHECK(fabs(m.T_sigma_deg - 180) < 1e-9);
            check_layout(&m, "pure rotation");
        }
    }

    /* the robust path fills it too (IRLS weights in H and S) */
    {
        const double T[3] = {0.38, -0.1, 0.92}, w[3] = {0.002, -0.001, 0.003};
        fm_test_flow(W, H, &cam, T, w, 2, 10, flow);
        add_noise(flow, sizeof flow / sizeof flow[0], sigma);
        for (int r = 0; r < 16; ++r)
            for (int c = 0; c < 20; ++c)
                flow[2 * (r * W + c)] += 3.0f;
        const fm_method ms[] = {FM_METHOD_BH_GENERAL, FM_METHOD_BH_ML2,
                                FM_METHOD_SUBSPACE_WHITENED, FM_METHOD_SUBSPACE_OPTIMIZED};
        for (int i = 0; i < 4; ++i) {
            CHECK_OK(fm_plan_estimate_robust(plan, ms[i], flow, NULL, FM_ROBUST_TUKEY, &m, NULL));
            check_layout(&m, fm_method_name(ms[i]));
        }
    }
    /* option covariance = 0 (throughput): the same T and Omega, bit for bit,
     * with cov, T_sigma_deg, sigma_px and kappa NaN; single, batched and
     * robust calls; the subspace methods skip it only without the pixel
     * check (which needs it), auto never; 2 is refused */
    {
        fm_options o;
        fm_options_init(&o);
        CHECK(o.covariance == 1);
        o.covariance = 2;
        fm_plan *bad = NULL;
        CHECK_STATUS(fm_plan_create(ctx, W, H, &cam, &o, &bad), FM_ERR_INVALID_ARGUMENT);
        CHECK(bad == NULL);
        o.covariance = 0;
        fm_plan *fast[2];
        CHECK_OK(fm_plan_create(ctx, W, H, &cam, &o, &fast[0]));
        o.pixel_check = 0;
        CHECK_OK(fm_plan_create(ctx, W, H, &cam, &o, &fast[1]));
        const double Tg[3] = {0.38, -0.1, 0.92}, wg[3] = {0.002, -0.001, 0.003};
        fm_test_flow(W, H, &cam, Tg, wg, 2, 10, flow);
        add_noise(flow, sizeof flow / sizeof flow[0], sigma);
        const fm_method ms[] = {FM_METHOD_BH_TRANSLATION, FM_METHOD_BH_ROTATION,
                                FM_METHOD_BH_GENERAL, FM_METHOD_BH_ML2,
                                FM_METHOD_SUBSPACE_WHITENED, FM_METHOD_SUBSPACE_OPTIMIZED,
                                FM_METHOD_AUTO};
        for (size_t i = 0; i < sizeof ms / sizeof ms[0]; ++i) {
            const int sub = ms[i] == FM_METHOD_SUBSPACE_WHITENED ||
                            ms[i] == FM_METHOD_SUBSPACE_OPTIMIZED;
            for (int f = 0; f < 2; ++f) {
                /* skipped: the Bruss-Horn methods on both fast plans, the
                 * subspace ones without the pixel check, auto never */
                const int skipped = ms[i] != FM_METHOD_AUTO && (!sub || f == 1);
                for (int robust = 0; robust < 2; ++robust) {
                    fm_motion a, b;
                    const fm_robust loss = robust ? FM_ROBUST_TUKEY : FM_ROBUST_NONE;
                    if (robust) {
                        CHECK_OK(fm_plan_estimate_robust(plan, ms[i], flow, NULL, loss, &a,
                                                         NULL));
                        CHECK_OK(fm_plan_estimate_robust(fast[f], ms[i], flow, NULL, loss, &b,
                                                         NULL));
                    } else {
                        CHECK_OK(fm_plan_estimate(plan, ms[i], flow, NULL, &a));
                        CHECK_OK(fm_plan_estimate(fast[f], ms[i], flow, NULL, &b));
                    }
                    CHECK(memcmp(a.T, b.T, sizeof a.T) == 0);
                    CHECK(memcmp(a.omega, b.omega, sizeof a.omega) == 0);
                    CHECK(isfinite(a.T_sigma_deg) && isfinite(a.cov[0]));
                    if (skipped) {
                        int nan = isnan(b.T_sigma_deg) && isnan(b.sigma_px) && isnan(b.kappa);
                        for (int k = 0; k < 25; ++k)
                            nan &= isnan(b.cov[k]);
                        if (!nan)
                            fprintf(stderr, "covariance=0: %s (pixel_check %d, robust %d) "
                                    "reports a covariance\n", fm_method_name(ms[i]), !f,
                                    robust);
                        CHECK(nan);
                    } else {
                        CHECK(b.T_sigma_deg == a.T_sigma_deg && b.cov[0] == a.cov[0]);
                    }
                }
            }
        }
        /* batches: the same per field */
        static float two[2 * W * H * 2];
        memcpy(two, flow, sizeof flow);
        memcpy(two + W * H * 2, flow, sizeof flow);
        fm_motion bm[2], one;
        CHECK_OK(fm_plan_estimate_batch(fast[1], FM_METHOD_BH_TRANSLATION, two, 2, 0, NULL, 0,
                                        bm, NULL));
        CHECK_OK(fm_plan_estimate(plan, FM_METHOD_BH_TRANSLATION, flow, NULL, &one));
        for (int f = 0; f < 2; ++f) {
            CHECK(memcmp(bm[f].T, one.T, sizeof one.T) == 0);
            CHECK(isnan(bm[f].T_sigma_deg) && isnan(bm[f].cov[0]));
        }
        fm_plan_destroy(fast[0]);
        fm_plan_destroy(fast[1]);
    }

    fm_plan_destroy(plan);
    fm_context_destroy(ctx);
    return fm_test_finish("test_covariance");
}
