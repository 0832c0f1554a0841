/* robust.c - estimation that survives independently moving objects and
 * gross flow errors, for every motion model.
 *
 * 1. Initialisation by least median of squares over tiles: the field is
 *    reduced to the moments of ~256 tiles in one pass; random sets of tiles
 *    give candidate motions, solved on the host from summed tile moments
 *    (the moments of a set are sums of tile moments), and the candidate
 *    whose median tile error is smallest wins. A moving object that covers
 *    less than half of the tiles cannot win the median. Candidates per model:
 *      general motion  six tiles, [BH] section 5 (eq. 72-75);
 *      translation     three tiles, the smallest eigenvector of their summed
 *                      G ([BH] section 3.3, eq. 38-40);
 *      rotation        three tiles, Omega = M^-1 n ([BH] section 4, eq. 66-70).
 * 2. Iteratively reweighted least squares at the pixel level: residuals
 *    (kernels/robust.cl: the flow error perpendicular to A T for the models
 *    with a depth per pixel, Omega = 0 for translation; the flow after the
 *    rotation, |u - B Omega|, for rotation), scale sigma = 1.4826 * the
 *    median |r| (for the 2-D residual of rotation, median |r| / sqrt(2 ln 2),
 *    the Rayleigh median), weights from the M-estimator's weight function,
 *    weighted moments, and the model's solve again from the current motion
 *    (general: Newton from the current T; translation: the smallest
 *    eigenvector of the weighted G; rotation: the weighted eq. 70). A step
 *    is one device pass (residuals, weights and weighted moments, with the
 *    scale of the step before: irls below); the host selects the median
 *    from the few residuals near the last one, and solves.
 * 3. fm_plan_estimate_robust (estimate.c, from these pieces): bh-general, bh-translation and bh-rotation use
 *    the final weights directly; the other methods run on the pixels whose
 *    final weight is at least 0.5 (an inlier mask ANDed with the caller's
 *    mask), bh-ml2 then on the pixels its own residuals select
 *    (fm__robust_reselect, below). Cauchy and Huber (whose weights never reach zero) follow a Tukey
 *    pass: the pixels Tukey rejects stay rejected, then the loss's own IRLS
 *    runs from the Tukey solution.
 * auto.c uses the same pieces (fm__robust_*). This file has no public entry
 * point and calls no estimator above it. */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "passes.h"

/* tuning constants for 95% efficiency under Gaussian noise */
double fm__loss_constant(fm_robust loss)
{
    switch (loss) {
    case FM_ROBUST_CAUCHY: return 2.3849;
    case FM_ROBUST_HUBER: return 1.345;
    case FM_ROBUST_TUKEY: return 4.6851;
    default: return 0;
    }
}

/* the robust pieces on the bound field with the plan's robust buffers */
fm_status fm__weighted_moments(fm_plan *p, fm_moments *out)
{
    return fm__pass_weighted_moments(p, &p->field, p->wts, out);
}

fm_status fm__residuals(fm_plan *p, const double T[3], const double w[3], int mode)
{
    return fm__pass_residuals(p, &p->field, T, w, mode, p->res, p->res_host);
}

fm_status fm__weights(fm_plan *p, int loss, double cs)
{
    return fm__pass_weights(p, p->res, loss, cs, p->wts);
}

fm_status fm__read_weights(fm_plan *p, float *dst)
{
    const size_t npix = (size_t)p->width * p->height;
    const cl_int err = clEnqueueReadBuffer(p->queue, p->wts, CL_TRUE, 0, npix * sizeof(float),
                                           dst, 0, NULL, NULL);
    return err == CL_SUCCESS ? FM_OK : fm__fail_cl(err, "reading the robust weights");
}

fm_status fm__write_weights(fm_plan *p, cl_mem dst, const float *src)
{
    const size_t npix = (size_t)p->width * p->height;
    const cl_int err = clEnqueueWriteBuffer(p->queue, dst, CL_TRUE, 0, npix * sizeof(float), src,
                                            0, NULL, NULL);
    return err == CL_SUCCESS ? FM_OK : fm__fail_cl(err, "writing the robust weights");
}

/* 1/Z of [EB] eq. 15 at (T, Omega) by the residual pass, its median over
 * the pixels of positive depth (auto's noise-corrected ML_2) or, with
 * magnitude, of |1/Z| over all (the disc below: T's sign need not be known) */
fm_status fm__median_inverse_depth(fm_plan *p, const double T[3], const double omega[3],
                                   int magnitude, double *med)
{
    *med = 0;
    fm_status s = fm__residuals(p, T, omega, FM_RES_INVERSE_DEPTH);
    if (s != FM_OK)
        return s;
    const size_t npix = (size_t)p->width * p->height;
    size_t n = 0;
    for (size_t i = 0; i < npix; ++i) {
        const float r = p->res_host[i];
        if (r == r && (magnitude || r > 0))
            p->sample[n++] = fabsf(r);
    }
    if (n > 0)
        *med = fm__select_kth(p->sample, n, n / 2);
    return FM_OK;
}

/* The disc about the focus of expansion that the ML_2 fits leave out
 * (general.c says why): |A T|^2 < amin2 = (FM_FOCUS_K sigma / median |1/Z|)^2,
 * the translational flow at the median inverse depth below FM_FOCUS_K times
 * the noise sigma (normalised units). amin2 = 0 (nothing left out) when
 * either is not positive. Uses p->res / p->res_host and p->sample. */
fm_status fm__focus_bound(fm_plan *p, const double T[3], const double omega[3], double sigma,
                          double *amin2)
{
    *amin2 = 0;
    double med;
    fm_status s = fm__median_inverse_depth(p, T, omega, 1, &med);
    if (s == FM_OK && med > 0 && sigma > 0 && isfinite(sigma / med))
        *amin2 = (FM_FOCUS_K * sigma / med) * (FM_FOCUS_K * sigma / med);
    return s;
}

fm_status fm__focus_bound_ml2(fm_plan *p, const fm_moments *m, const double T[3],
                              const double omega[3], double *amin2)
{
    *amin2 = 0;
    fm_status s = fm__robust_prepare(p);
    if (s != FM_OK)
        return s;
    fm__set_scale_floor(p, m);
    if ((s = fm__residuals(p, T, omega, 0)) != FM_OK)
        return s;
    return fm__focus_bound(p, T, omega, fm__robust_scale(p, 0, NULL), amin2);
}

/* The columns [*c0, *c1) of a row outside which no pixel of the disc can
 * lie: |a| = |-T0 + x T2| < sqrt(amin2) needs x within sqrt(amin2) / |T2| of
 * T0 / T2; the range is widened by two columns and a relative 1e-9 so that
 * the rounding of this bound never drops a pixel the exact test takes (the
 * test itself is made on every column inside: a is rounded within ~1e-16
 * (1 + |x|), far below two columns while |T2| >= 1e-6). The whole row for
 * a smaller |T2| (a lateral T, whose disc is a band anyway). */
static void focus_columns(const fm_plan *p, const double T[3], double amin2, int *c0, int *c1)
{
    *c0 = 0;
    *c1 = p->width;
    if (!(fabs(T[2]) >= 1e-6))
        return;
    const double half = sqrt(amin2) / fabs(T[2]) * (1 + 1e-9), mid = T[0] / T[2];
    if (!isfinite(half) || !isfinite(mid))
        return;
    const double lo = (mid - half) * p->camera.fx + p->camera.cx - 2,
                 hi = (mid + half) * p->camera.fx + p->camera.cx + 2;
    if (lo > *c0)
        *c0 = lo < p->width ? (int)lo : p->width;
    if (hi < *c1)
        *c1 = hi > *c0 ? (int)hi + 1 : *c0;
}

size_t fm__focus_mark(const fm_plan *p, const double T[3], double amin2, float *img, int how)
{
    size_t out = 0;
    /* only the columns that can hold the disc are tested (a pixel outside
     * has weight 1 and keeps its residual): the disc is at most a quarter
     * of the image, a full scan was 6% of auto's time at 640 x 480 */
    int cb = 0, ce = p->width;
    if (how != FM_FOCUS_WEIGHTS || !img)
        focus_columns(p, T, amin2, &cb, &ce);
    for (int r = 0; r < p->height; ++r) {
        const double y = (r - p->camera.cy) / p->camera.fy, b = -T[1] + y * T[2];
        float *d = img ? img + (size_t)r * p->width : NULL;
        if (!(b * b < amin2) && !(d && how == FM_FOCUS_WEIGHTS))
            continue; /* a^2 + b^2 >= b^2: no pixel of this row is in */
        for (int c = cb; c < ce; ++c) {
            const double a = -T[0] + (c - p->camera.cx) / p->camera.fx * T[2];
            const int in = a * a + b * b < amin2;
            out += in;
            if (d && how == FM_FOCUS_WEIGHTS)
                d[c] = in ? 0.f : 1.f;
            else if (d && in)
                d[c] = NAN;
        }
    }
    return out;
}

/* sigma from the median med of |r| for residual mode `mode` (below) */
static double scale_of_median(const fm_plan *p, int mode, double med)
{
    const double sc = (mode & FM_RES_FLOW) ? med / 1.1774100225154747 : 1.4826 * med;
    /* On noise-free flow the residuals of the right motion are float32
     * rounding, ~1e-7 of the flow, and their median is smaller still: a scale
     * from them would make the rounding of the larger flows an "outlier" (the
     * IRLS kept 19-80% of a noise-free field). The floor keeps such
     * residuals at weight ~1 (32 ulp of the rms flow: a real flow noise this
     * small is below what float32 flow can carry anyway). */
    return fmax(sc, p->scale_floor);
}

/* The residual scale sigma (per flow component, normalised units) from the
 * residuals in p->res_host: 1.4826 * median |r| (the MAD about zero) for the
 * 1-D residual across A T; for the length of the 2-D residual (mode
 * FM_RES_FLOW) median |r| / sqrt(2 ln 2), the median of a Rayleigh
 * distribution of scale sigma. Uses p->sample as scratch. */
double fm__robust_scale(fm_plan *p, int mode, size_t *nvalid)
{
    const size_t npix = (size_t)p->width * p->height;
    size_t n = 0;
    const double med = fm__median_abs(p->res_host, npix, p->sample, &n);
    if (nvalid)
        *nvalid = n;
    if (n == 0)
        return 0;
    return scale_of_median(p, mode, med);
}

void fm__set_scale_floor(fm_plan *p, const fm_moments *m)
{
    const double ms = m->n_valid > 0 ? (m->G[0] + m->G[1]) / (double)m->n_valid : 0;
    p->scale_floor = ms > 0 ? 32.0 * FLT_EPSILON * sqrt(ms) : 0;
}

static uint64_t rng_next(uint64_t *s)
{
    *s ^= *s >> 12;
    *s ^= *s << 25;
    *s ^= *s >> 27;
    return *s * 2685821657736338717ull;
}

void fm__tiles_free(fm_tiles *t)
{
    memset(t, 0, sizeof *t); /* the arrays are the plan's */
}

/* One pass of tile moments (unweighted), prepared for the host searches,
 * into the plan's tile scratch (FM_TILES^2 tiles at most: ntx, nty <=
 * FM_TILES below). */
fm_status fm__tiles_create(fm_plan *p, fm_tiles *t)
{
    memset(t, 0, sizeof *t);
    fm_status s = fm__robust_prepare(p); /* the tile scratch; at once when made */
    if (s != FM_OK)
        return s;
    int ntx = FM_TILES;
    if ((size_t)ntx > p->max_batch)
        ntx = (int)p->max_batch;
    if (ntx > p->width / 8)
        ntx = p->width / 8 > 0 ? p->width / 8 : 1;
    const int tile_w = ((p->width + ntx - 1) / ntx + 7) & ~7;
    ntx = (p->width + tile_w - 1) / tile_w;
    int nty = FM_TILES < p->height ? FM_TILES : p->height;
    const int tile_h = (p->height + nty - 1) / nty;
    nty = (p->height + tile_h - 1) / tile_h;
    const double *partials;
    s = fm__pass_tile_moments(p, &p->field, ntx, tile_w, &partials);
    if (s != FM_OK)
        return s;
    const int nt = ntx * nty;
    const size_t rs = fm__general_region_size();
    t->tm = p->tile_tm;
    t->prep = p->tile_prep;
    t->err = p->tile_err;
    t->usable = p->tile_usable;
    t->nt = nt;
    for (int ty = 0; ty < nty; ++ty)
        for (int tx = 0; tx < ntx; ++tx) {
            double sum[FM_NMOM] = {0};
            for (int r = ty * tile_h; r < (ty + 1) * tile_h && r < p->height; ++r) {
                const double *row = partials + ((size_t)r * ntx + tx) * FM_NMOM;
                for (int j = 0; j < FM_NMOM; ++j)
                    sum[j] += row[j];
            }
            const int k = ty * ntx + tx;
            fm__scale_sums(p, sum, &t->tm[k]);
            fm__general_region_prepare(&t->tm[k], t->prep + rs * k);
            if (t->tm[k].n_valid >= 16)
                t->usable[t->nu++] = k;
        }
    return FM_OK;
}

/* add the sums of tile moments b into a */
static void moments_add(fm_moments *a, const fm_moments *b)
{
    double *dst = (double *)&a->G;
    const double *src = (const double *)&b->G;
    for (size_t j = 0; j < (sizeof *a - offsetof(fm_moments, G)) / sizeof(double); ++j)
        dst[j] += src[j];
    a->n_valid += b->n_valid;
}

/* the squared 2-D flow residual of a region for rotation Omega (no
 * translation): sum |u|^2 - 2 Omega . n + Omega^T M Omega ([BH] eq. 63, 66-68) */
static double rotation_region_error(const fm_moments *m, const double w[3])
{
    double M[9], n[3];
    fm__rotation_normal(m, M, n);
    double wMw = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            wMw += w[i] * M[i * 3 + j] * w[j];
    return m->G[0] + m->G[1] - 2 * (w[0] * n[0] + w[1] * n[1] + w[2] * n[2]) + wMw;
}

/* Least median of squares over the tiles for one model: the candidate
 * (T, Omega) whose median tile error (per pixel) is smallest. */
static fm_status lmeds(fm_plan *p, const fm_tiles *t, fm_model model, double T[3], double w[3])
{
    const int need = model == FM_MODEL_GENERAL ? 6 : 3;
    if (t->nu < need)
        return fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS,
                        "robust estimation needs at least %d tiles with 16 valid pixels, "
                        "found %d", need, t->nu);
    const size_t rs = fm__general_region_size();
    uint64_t rng = p->options.seed * 0x9E3779B97F4A7C15ull + 0x632BE59BD9B4E019ull +
                   (uint64_t)model;
    const int hyps = 120;
    double best = HUGE_VAL;
    for (int h = 0; h < hyps; ++h) {
        fm_moments ms;
        memset(&ms, 0, sizeof ms);
        int pick[6];
        for (int a = 0; a < need; ++a) {
            int k, dup;
            do {
                k = t->usable[rng_next(&rng) % (uint64_t)t->nu];
                dup = 0;
                for (int b = 0; b < a; ++b)
                    dup |= pick[b] == k;
            } while (dup);
            pick[a] = k;
            moments_add(&ms, &t->tm[k]);
        }
        double Th[3] = {0, 0, 0}, wh[3] = {0, 0, 0};
        if (model == FM_MODEL_GENERAL) {
            double E;
            int ev = 0, conv = 0;
            if (fm__general_fit(&ms, 300, NULL, 30, p->lattice, Th, wh, &E, &ev, &conv) != FM_OK)
                continue;
        } else if (model == FM_MODEL_TRANSLATION) {
            double G[9], vals[3], vecs[9];
            fm__sym3_unpack(ms.G, G);
            if (fm__sym3_eigen(G, vals, vecs) != FM_OK || !(vals[1] > vals[0]))
                continue;
            Th[0] = vecs[0]; Th[1] = vecs[3]; Th[2] = vecs[6];
        } else {
            fm_motion tmp;
            memset(&tmp, 0, sizeof tmp);
            if (fm__bh_rotation(&ms, &tmp) != FM_OK)
                continue;
            memcpy(wh, tmp.omega, sizeof wh);
        }
        for (int a = 0; a < t->nu; ++a) {
            const int k = t->usable[a];
            double e;
            if (model == FM_MODEL_ROTATION) {
                e = rotation_region_error(&t->tm[k], wh);
            } else if (model == FM_MODEL_TRANSLATION) {
                double G[9];
                fm__sym3_unpack(t->tm[k].G, G);
                e = 0;
                for (int i = 0; i < 3; ++i)
                    for (int j = 0; j < 3; ++j)
                        e += Th[i] * G[i * 3 + j] * Th[j];
            } else {
                e = fm__general_region_error(t->prep + rs * k, Th, wh);
            }
            t->err[a] = e / (double)t->tm[k].n_valid;
        }
        /* median tile error (select on a copy) */
        float *tmp = p->sample;
        for (int a = 0; a < t->nu; ++a)
            tmp[a] = (float)t->err[a];
        const double med = fm__select_kth(tmp, (size_t)t->nu, (size_t)t->nu / 2);
        if (med < best) {
            best = med;
            memcpy(T, Th, sizeof Th);
            memcpy(w, wh, sizeof wh);
        }
    }
    if (!isfinite(best))
        return fm__fail(FM_ERR_DEGENERATE, "no candidate %s could be fitted to the tiles",
                        model == FM_MODEL_GENERAL ? "motion"
                        : model == FM_MODEL_TRANSLATION ? "translation" : "rotation");
    return FM_OK;
}

/* the model's residual mode for kernels/robust.cl */
int fm__residual_mode(fm_model model)
{
    return (model == FM_MODEL_ROTATION || model == FM_MODEL_NONE) ? FM_RES_FLOW : 0;
}

/* Solve the model from weighted moments, starting (general) from T. */
static fm_status model_solve(fm_plan *p, fm_model model, const fm_moments *mw, double T[3],
                             double w[3], double *E, int *evals, int *conv)
{
    if (model == FM_MODEL_GENERAL) {
        const double T0[3] = {T[0], T[1], T[2]};
        int ev = 0;
        fm_status s = fm__general_fit(mw, 0, T0, p->options.max_iterations, NULL, T, w, E, &ev,
                                      conv);
        *evals += ev;
        return s;
    }
    fm_motion tmp;
    memset(&tmp, 0, sizeof tmp);
    if (model == FM_MODEL_TRANSLATION) {
        double G[9], vals[3], vecs[9];
        fm__sym3_unpack(mw->G, G);
        fm_status s = fm__sym3_eigen(G, vals, vecs);
        if (s != FM_OK)
            return s;
        if (!(vals[2] > 0))
            return fm__fail(FM_ERR_DEGENERATE, "the weighted flow vanishes: the translation "
                            "direction is undefined");
        T[0] = vecs[0]; T[1] = vecs[3]; T[2] = vecs[6];
        w[0] = w[1] = w[2] = 0;
        *E = fmax(vals[0], 0.0);
        *conv = 1;
        return FM_OK;
    }
    fm_status s = fm__bh_rotation(mw, &tmp);
    if (s != FM_OK)
        return s;
    memcpy(w, tmp.omega, 3 * sizeof(double));
    T[0] = T[1] = T[2] = 0;
    *E = tmp.residual * (double)(mw->n_valid > 0 ? mw->n_valid : 1);
    *conv = 1;
    return FM_OK;
}

/* a scale of 0 (an exact fit): a tiny one, so that any non-zero residual is
 * an outlier */
static double nonzero_scale(double scale)
{
    return scale > 0 ? scale : 1e-12;
}

/* The median of |r| of the residuals the last IRLS pass left in p->res, in
 * *med: from the pass's bracket (count: below, in, valid) when it holds
 * rank nvalid / 2 (the values in it, p->sel, then select the rank among
 * them alone), else from all of p->res read back (fm__median_abs). The
 * same value either way: the (nvalid / 2)-th smallest |r|. */
static fm_status irls_median(fm_plan *p, const int64_t count[3], int have_bracket, double *med)
{
    const size_t npix = (size_t)p->width * p->height;
    if (have_bracket) {
        const int64_t k = count[2] / 2;
        if (count[2] == 0) {
            *med = 0;
            return FM_OK;
        }
        if (k >= count[0] && k < count[0] + count[1]) {
            const cl_int err = clEnqueueReadBuffer(p->queue, p->sel, CL_TRUE, 0,
                                                   (size_t)count[1] * sizeof(float), p->sample,
                                                   0, NULL, NULL);
            if (err != CL_SUCCESS)
                return fm__fail_cl(err, "reading the residuals of the median's bracket");
            *med = fm__select_kth(p->sample, (size_t)count[1], (size_t)(k - count[0]));
            return FM_OK;
        }
    }
    const cl_int err = clEnqueueReadBuffer(p->queue, p->res, CL_TRUE, 0, npix * sizeof(float),
                                           p->res_host, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "reading the robust residuals");
    size_t n;
    *med = fm__median_abs(p->res_host, npix, p->sample, &n);
    return FM_OK;
}

/* The step below which the IRLS of a model with T stops: 1% of a rough
 * angular error of T, sqrt(E / (n lambda_2)) rad (E the weighted objective
 * at the step's solution, lambda_2 the middle eigenvalue of the weighted G,
 * n the weights' sum: [BH] eq. 38's perturbation with the residual's
 * variance E / n; for general motion lambda_2 also holds the rotation's
 * flow, so the error is underestimated, on the safe side), at most
 * FM_IRLS_TOL_MAX rad. The steps shrink geometrically, so the fixed point
 * is about one step away: far inside the estimate's own error, where the
 * fixed 1.4e-7 rad of estimate.c took 11 steps for robust bh-translation
 * at 640 x 480 (8 at 1e-5). 0 when the numbers are not usable. */
#define FM_IRLS_TOL_MAX 1e-5
static double step_tol(const fm_moments *mw, double E)
{
    double G[9], vals[3], vecs[9];
    fm__sym3_unpack(mw->G, G);
    if (!(mw->geom[0] > 0) || !(E >= 0) || fm__sym3_eigen(G, vals, vecs) != FM_OK ||
        !(vals[1] > 0))
        return 0;
    const double sd = sqrt(E / (mw->geom[0] * vals[1]));
    return isfinite(sd) ? fmin(0.01 * sd, FM_IRLS_TOL_MAX) : 0;
}

/* IRLS for one model from fit->T, fit->omega; leaves the final weights in
 * p->wts, their moments in fit->mw and the final residual scale. Each step
 * is one pass (fm__pass_irls: residuals, weights, weighted moments) whose
 * weights take the scale of the previous step's residuals: one step
 * behind, where separate passes took the median of the current residuals
 * first. The fixed point is the same (there the two scales agree). The
 * pass also gathers the residuals within a factor of the last median (three
 * times its last relative change, 1.005-1.1), from which the host selects
 * the new median exactly (irls_median; a few per cent of the pixels read
 * back instead of all, and all only when the median left the bracket: at
 * 640 x 480 the full median was a third of a robust estimate's time). The translation
 * model's steps need only n and G of the moments. */
#define FM_BRACKET_MIN 1.005
#define FM_BRACKET_MAX 1.1
static fm_status irls(fm_plan *p, fm_model model, fm_robust loss, int max_it, double tol,
                      fm_rfit *fit)
{
    const int mode = fm__residual_mode(model);
    const double zero[3] = {0, 0, 0};
    double *T = fit->T, *w = fit->omega;
    const double *wr = model == FM_MODEL_TRANSLATION ? zero : w; /* Omega of the residual */
    const double c = fm__loss_constant(loss);
    fm_status s = fm__residuals(p, T, wr, mode);
    if (s != FM_OK)
        return s;
    size_t nv;
    double med = fm__median_abs(p->res_host, (size_t)p->width * p->height, p->sample, &nv);
    double width = FM_BRACKET_MAX; /* the bracket's factor */
    int it;
    for (it = 0; it < max_it; ++it) {
        const double scale = nonzero_scale(nv > 0 ? scale_of_median(p, mode, med) : 0);
        const float bracket[2] = {(float)(med / width), (float)(med * width)};
        int64_t count[3] = {0, 0, 0};
        /* step 0's residuals are those of the start, whose median is known */
        const int use_bracket = it > 0 && med > 0 && isfinite(bracket[1]);
        if ((s = fm__pass_irls(p, &p->field, T, wr, mode, loss, c * scale,
                               model != FM_MODEL_TRANSLATION, p->res, p->wts,
                               use_bracket ? bracket : NULL, p->sel, p->sel_counts, count,
                               &fit->mw)) != FM_OK)
            return s;
        const double T0[3] = {T[0], T[1], T[2]}, w0[3] = {w[0], w[1], w[2]};
        if ((s = model_solve(p, model, &fit->mw, T, w, &fit->E, &fit->evals, &fit->conv)) !=
            FM_OK)
            return s;
        double change;
        if (model == FM_MODEL_ROTATION) {
            const double d = fmax(fabs(w[0] - w0[0]), fmax(fabs(w[1] - w0[1]), fabs(w[2] - w0[2])));
            const double mag = fmax(fabs(w[0]), fmax(fabs(w[1]), fabs(w[2])));
            change = d <= tol * mag || d == 0 ? 0 : 1;
        } else {
            const double t = fmax(tol, step_tol(&fit->mw, fit->E));
            change = 1 - fabs(T[0] * T0[0] + T[1] * T0[1] + T[2] * T0[2]);
            change = change < 0.5 * t * t ? 0 : 1; /* angle below t (rad) */
        }
        /* the median of the residuals at (T0, w0), for the next step; the
         * next bracket three times as wide as this step's change */
        const double med0 = med;
        if (it > 0 && (s = irls_median(p, count, use_bracket, &med)) != FM_OK)
            return s;
        nv = use_bracket ? (size_t)count[2] : nv;
        if (change == 0) {
            ++it;
            fit->irls_conv = 1;
            break;
        }
        const double rel = it > 0 && med0 > 0 ? 3 * fabs(med / med0 - 1) : FM_BRACKET_MAX - 1;
        width = 1 + fmin(fmax(rel, FM_BRACKET_MIN - 1), FM_BRACKET_MAX - 1);
    }
    fit->iterations += it;
    /* final weights for the result: at the final T with the scale of the
     * last step's residuals (one step behind as in the loop; on
     * convergence that step's T is within tol of the final one) */
    fit->scale = nonzero_scale(nv > 0 ? scale_of_median(p, mode, med) : 0);
    return fm__pass_irls(p, &p->field, T, wr, mode, loss, c * fit->scale, 1, p->res, p->wts, NULL,
                         p->sel, p->sel_counts, NULL, &fit->mw);
}

fm_status fm__robust_fit(fm_plan *p, const fm_tiles *t, const fm_moments *all, fm_model model,
                         fm_robust loss, int start_given, int max_it, double tol, fm_rfit *fit)
{
    if (!start_given) {
        memset(fit, 0, sizeof *fit);
        fm_status s = lmeds(p, t, model, fit->T, fit->omega);
        if (s == FM_ERR_TOO_FEW_CONSTRAINTS) {
            /* too few tiles for a median (a small or mostly masked field):
             * start from the plain least-squares fit of the whole field */
            int ev = 0;
            fm_moments m = *all;
            s = model_solve(p, model, &m, fit->T, fit->omega, &fit->E, &ev, &fit->conv);
            if (model == FM_MODEL_GENERAL && s == FM_OK)
                s = fm__general_fit(all, FM_LATTICE_MAX_GRID, NULL, p->options.max_iterations,
                                    p->lattice, fit->T, fit->omega, &fit->E, &ev, &fit->conv);
        }
        if (s != FM_OK)
            return s;
    }
    fit->model = model;
    return irls(p, model, loss, max_it, tol, fit);
}

/* The inliers of a general-motion estimate by its own residuals: on the
 * field bound with mask, the residual across A T at (T, Omega) (the ML_2
 * residual, [BH] eq. 17), its robust scale, the loss's weights into wbuf,
 * inliers = weight >= 0.5 and mask. The robust bh-ml2 (estimate.c) selects
 * its pixels this way from its own estimate, not from the ML_ab fit of the
 * IRLS: where ML_ab is biased (5% noise, T 30 deg off the axis: 12 deg),
 * its residuals single out the pixels that pull towards its bias, and ML_2
 * on them inherits a part of it (measured 1.3-2.2 deg off at T_sigma 0.3,
 * outside every 95% cone). */
fm_status fm__robust_reselect(fm_plan *p, const float *flow, const uint8_t *mask, fm_robust loss,
                              const double T[3], const double omega[3], uint8_t *inliers,
                              float *wbuf)
{
    const size_t npix = (size_t)p->width * p->height;
    fm_status s = fm__plan_bind(p, flow, mask);
    if (s == FM_OK)
        s = fm__residuals(p, T, omega, 0);
    if (s == FM_OK) {
        double scale = fm__robust_scale(p, 0, NULL);
        if (!(scale > 0))
            scale = 1e-12;
        s = fm__weights(p, loss, fm__loss_constant(loss) * scale);
    }
    if (s == FM_OK)
        s = fm__read_weights(p, wbuf);
    for (size_t i = 0; s == FM_OK && i < npix; ++i)
        inliers[i] = wbuf[i] >= 0.5f && (!mask || mask[i]);
    fm__plan_unbind(p);
    return s;
}
