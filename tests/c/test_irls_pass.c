/* test_irls_pass.c - the one-pass IRLS step (kernels/robust.cl fm_irls,
 * passes.c fm__pass_irls) against the three passes it replaces: for every
 * residual mode and loss, on a field with a ragged row end (97 columns),
 * invalid pixels and a mask, the residuals, the weights and the weighted
 * moments are the same bits as fm_residuals + fm_weights + fm_moments_w,
 * the translation-only moments carry the same n and G, and the median's
 * bracket holds exactly the |r| in [lo, hi) with the right counts.
 * Internal (compiled against the static library and its headers). */
#include "test_util.h"

#include "internal.h"
#include "passes.h"

static int cmp_float(const void *a, const void *b)
{
    const float x = *(const float *)a, y = *(const float *)b;
    return x < y ? -1 : x > y;
}

static int same_moments(const fm_moments *a, const fm_moments *b, int full)
{
    if (a->n_valid != b->n_valid || memcmp(a->G, b->G, sizeof a->G) != 0)
        return 0;
    if (!full)
        return 1;
    return memcmp(a->geom, b->geom, sizeof a->geom) == 0 &&
           memcmp(a->flow_u, b->flow_u, sizeof a->flow_u) == 0 &&
           memcmp(a->flow_v, b->flow_v, sizeof a->flow_v) == 0;
}

int main(void)
{
    fm_context *ctx = fm_test_context();
    const int w = 97, h = 61;
    const size_t npix = (size_t)w * h;
    const fm_camera cam = {90, 88, 47.3, 30.1};
    fm_plan *p = NULL;
    CHECK_OK(fm_plan_create(ctx, w, h, &cam, NULL, &p));
    float *flow = malloc(sizeof(float) * 2 * npix);
    uint8_t *mask = malloc(npix);
    float *r1 = malloc(npix * sizeof(float)), *r2 = malloc(npix * sizeof(float));
    float *w1 = malloc(npix * sizeof(float)), *w2 = malloc(npix * sizeof(float));
    float *in_host = malloc(npix * sizeof(float)), *in_dev = malloc(npix * sizeof(float));
    double T[3] = {0.3, -0.2, 1};
    fm_test_unit(T);
    const double om[3] = {0.01, -0.02, 0.015};
    fm_test_flow(w, h, &cam, T, om, 2, 8, flow);
    for (size_t i = 0; i < npix; ++i) {
        flow[2 * i] += (float)(0.3 * (fm_test_uniform() - 0.5));
        flow[2 * i + 1] += (float)(0.3 * (fm_test_uniform() - 0.5));
        mask[i] = fm_test_uniform() > 0.1;
    }
    flow[2 * 5] = NAN;          /* invalid pixels */
    flow[2 * 300 + 1] = 1e10f;  /* the .flo "unknown" */
    /* a slightly wrong motion, so that the residuals are not all noise */
    const double Tm[3] = {0.28, -0.21, 0.94}, wm[3] = {0.011, -0.019, 0.014};
    CHECK_OK(fm__robust_prepare(p));
    const int modes[3] = {0, FM_RES_FLOW, FM_RES_DEPTH_POSITIVE};
    for (int withmask = 0; withmask < 2; ++withmask) {
        CHECK_OK(fm__plan_bind(p, flow, withmask ? mask : NULL));
        for (int mi = 0; mi < 3; ++mi)
            for (int loss = 1; loss <= 4; ++loss) {
                const int mode = modes[mi];
                const double cs = 0.004;
                fm_moments ma, mb, mt;
                /* the three passes */
                CHECK_OK(fm__pass_residuals(p, &p->field, Tm, wm, mode, p->res, r1));
                CHECK_OK(fm__pass_weights(p, p->res, loss, cs, p->wts));
                CHECK_OK(fm__read_weights(p, w1));
                CHECK_OK(fm__pass_weighted_moments(p, &p->field, p->wts, &ma));
                /* the median of |r| (what the bracket is around) */
                size_t nv = 0;
                const float med = fm__median_abs(r1, npix, w2, &nv);
                const float br[2] = {med / 1.05f, med * 1.05f};
                /* the one pass, with the bracket */
                int64_t count[3] = {-1, -1, -1};
                memset(r2, 0, npix * sizeof(float));
                CHECK_OK(fm__pass_irls(p, &p->field, Tm, wm, mode, loss, cs, 1, p->res, p->wts,
                                       br, p->sel, p->sel_counts, count, &mb));
                CHECK(clEnqueueReadBuffer(p->queue, p->res, CL_TRUE, 0, npix * sizeof(float),
                                          r2, 0, NULL, NULL) == CL_SUCCESS);
                CHECK_OK(fm__read_weights(p, w2));
                CHECK(memcmp(r1, r2, npix * sizeof(float)) == 0);
                CHECK(memcmp(w1, w2, npix * sizeof(float)) == 0);
                CHECK(same_moments(&ma, &mb, 1));
                /* the bracket: counts and values */
                int64_t below = 0, nin = 0, valid = 0;
                for (size_t i = 0; i < npix; ++i) {
                    const float a = fabsf(r1[i]);
                    valid += a == a;
                    below += a < br[0];
                    if (a >= br[0] && a < br[1])
                        in_host[nin++] = a;
                }
                CHECK(count[0] == below && count[1] == nin && count[2] == valid);
                CHECK(valid == (int64_t)nv && nin > 0);
                if (count[1] == nin && nin > 0) {
                    CHECK(clEnqueueReadBuffer(p->queue, p->sel, CL_TRUE, 0,
                                              (size_t)nin * sizeof(float), in_dev, 0, NULL,
                                              NULL) == CL_SUCCESS);
                    qsort(in_host, (size_t)nin, sizeof(float), cmp_float);
                    qsort(in_dev, (size_t)nin, sizeof(float), cmp_float);
                    CHECK(memcmp(in_host, in_dev, (size_t)nin * sizeof(float)) == 0);
                    /* the median from the bracket is the full one */
                    if (below <= valid / 2 && valid / 2 < below + nin)
                        CHECK(in_host[valid / 2 - below] == med);
                }
                /* the translation-only sums: the same n and G, no bracket */
                CHECK_OK(fm__pass_irls(p, &p->field, Tm, wm, mode, loss, cs, 0, p->res, p->wts,
                                       NULL, p->sel, p->sel_counts, NULL, &mt));
                CHECK(same_moments(&ma, &mt, 0));
            }
        fm__plan_unbind(p);
    }
    free(flow);
    free(mask);
    free(r1);
    free(r2);
    free(w1);
    free(w2);
    free(in_host);
    free(in_dev);
    fm_plan_destroy(p);
    fm_context_destroy(ctx);
    return fm_test_finish("test_irls_pass");
}
