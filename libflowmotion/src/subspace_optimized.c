/* subspace_optimized.c - Earnshaw & Blostein's optimised subspace method
 * ([EB] section 2.7): T is searched on the great circle T(phi) = cos(phi)
 * v1 + sin(phi) v2 (eq. 16) of the two smallest eigenvectors of the
 * constraint matrix D (eq. 5, subspace.c), minimising the ML_2 residual
 * after the best Omega (the given-T solve of [EB] eq. 14, given_t.c), with
 * the eigenvector swapping test of [EB] 4.1 folded into the start.
 *
 * Called by subspace.c (fm__subspace) for FM_METHOD_SUBSPACE_OPTIMIZED;
 * one given-T pass per evaluation on the bound field; the full-field finish
 * leaves out the disc about the focus of expansion (phi_disc, with robust.c's
 * fm__focus_bound_ml2 / fm__focus_mark, in the plan's robust buffers), nothing
 * allocated after the first call. The 1-D minimiser is Brent's (sphere.c). */
#include <math.h>
#include <string.h>

#include "passes.h"

#define FM_PI 3.14159265358979323846

/* the ML_2 residual after the best Omega for T(phi) (eq. 16), on every
 * step-th row; HUGE_VAL where eq. 14 is singular */
static fm_status phi_eval(fm_plan *p, const double v1[3], const double v2[3], double phi,
                          int step, cl_mem wts, double *E)
{
    double T[3], w[3], n;
    for (int i = 0; i < 3; ++i)
        T[i] = cos(phi) * v1[i] + sin(phi) * v2[i];
    fm_status s = fm__given_t_ex(p, T, 1, 1, 0.0, 0.0, step, wts, E, w, &n, NULL);
    if (s == FM_ERR_DEGENERATE) {
        *E = HUGE_VAL;
        return FM_OK;
    }
    return s;
}

typedef struct {
    fm_plan *p;
    const double *v1, *v2;
    int step;
} phi_ctx;

static fm_status phi_fn(void *ctx, double phi, double *E)
{
    const phi_ctx *c = (const phi_ctx *)ctx;
    return phi_eval(c->p, c->v1, c->v2, phi, c->step, NULL, E);
}

/* The disc about the focus of expansion at T (the pixels whose
 * translational flow at the median inverse depth is below 4 sigma, sigma the
 * MAD scale of the ML_2 residual at (T, Omega(T)) on the pixels of wts):
 * general.c's comment above fm__bh_ml2 says why bh-ml2 leaves them out; the
 * in-plane part of this method is the same pixel-level ML_2 minimisation,
 * and its first-order cone under-covered the same way (FOV 30, T on the
 * axis, Laplace 5%: normalised in-plane variance 1.29, 92.4% in the 95%
 * cone; bench/results/README.md). 0/1 weights into img; *left the count, 0
 * when the disc is not used (none, or over a quarter of the image: the
 * translation test's case). */
static fm_status phi_disc(fm_plan *p, const fm_moments *m, const double T[3], cl_mem wts,
                          float *img, size_t *left)
{
    *left = 0;
    double w[3], E, n, amin2 = 0;
    fm_status s = fm__given_t_ex(p, T, 1, 1, 0.0, 0.0, 1, wts, &E, w, &n, NULL);
    if (s == FM_ERR_DEGENERATE)
        return FM_OK;
    if (s != FM_OK)
        return s;
    if ((s = fm__focus_bound_ml2(p, m, T, w, &amin2)) != FM_OK)
        return s;
    const size_t npix = (size_t)p->width * p->height;
    const size_t k = amin2 > 0 ? fm__focus_mark(p, T, amin2, img, FM_FOCUS_WEIGHTS) : 0;
    *left = k <= npix / 4 ? k : 0;
    return FM_OK;
}

/* the full-field finish from x: Newton steps on phi from parabolas through
 * three values (E is nearly quadratic near its minimum, so one or two steps
 * reach the full-field minimum from the coarse one), each accepted only if
 * it lowers E */
static fm_status phi_finish(fm_plan *p, const double v1[3], const double v2[3], cl_mem wts,
                            double lim, double *x, int *evals)
{
    const double dphi = 1e-3;
    double f0;
    fm_status s = phi_eval(p, v1, v2, *x, 1, wts, &f0);
    if (s != FM_OK)
        return s;
    ++*evals;
    for (int it = 0; it < 6; ++it) {
        double fm, fp;
        if ((s = phi_eval(p, v1, v2, *x - dphi, 1, wts, &fm)) != FM_OK ||
            (s = phi_eval(p, v1, v2, *x + dphi, 1, wts, &fp)) != FM_OK)
            return s;
        *evals += 2;
        const double curv = fm - 2 * f0 + fp;
        if (!(curv > 0))
            break;
        double dx = 0.5 * dphi * (fm - fp) / curv;
        if (fabs(dx) > lim)
            dx = dx > 0 ? lim : -lim;
        double fv;
        if ((s = phi_eval(p, v1, v2, *x + dx, 1, wts, &fv)) != FM_OK)
            return s;
        ++*evals;
        if (!(fv < f0))
            break;
        *x += dx;
        f0 = fv;
        if (fabs(dx) < 1e-8)
            break;
    }
    return FM_OK;
}

fm_status fm__optimize_phi(fm_plan *p, const fm_moments *m, const double v1[3],
                           const double v2[3], fm_motion *out, cl_mem *fw)
{
    *fw = NULL;
    /* eigenvector swapping ([EB] 4.1): start from whichever of v1, v2 fits
     * the flow better. We evaluate them among 12 directions evenly spaced
     * over phi in [0, pi) (v1 at 0, v2 at pi/2), on the coarse objective
     * (every n-th row), and start from the best: a superset of the paper's
     * test that also finds the basin when T lies between v1 and v2. The
     * result reports a swap when the start is nearer v2 than v1. */
    fm_status s;
    const int step = fm__given_t_coarse_step(p), nscan = 12;
    double centre = 0.0, fbest = HUGE_VAL;
    for (int i = 0; i < nscan; ++i) {
        const double ph = i * FM_PI / nscan;
        double e;
        if ((s = phi_eval(p, v1, v2, ph, step, NULL, &e)) != FM_OK)
            return s;
        if (e < fbest) {
            fbest = e;
            centre = ph;
        }
    }
    int evals = nscan;
    if (fabs(sin(centre)) > fabs(cos(centre)))
        out->flags |= FM_FLAG_SWAPPED;
    /* Brent's minimiser on [centre - pi/12, centre + pi/12] to |dphi| < 1e-9 */
    double x;
    int conv = 0;
    phi_ctx pc = {p, v1, v2, step};
    if ((s = fm__brent(phi_fn, &pc, centre - FM_PI / nscan, centre + FM_PI / nscan, centre,
                       fbest, p->options.max_iterations, &x, &evals, &conv)) != FM_OK)
        return s;
    /* the disc about the focus of this T left out (phi_disc), then the
     * full-field finish; the disc centred again on the refined T, and the
     * finish once more if that changed it (as bh-ml2, general.c) */
    const size_t npix = (size_t)p->width * p->height;
    double T[3];
    for (int i = 0; i < 3; ++i)
        T[i] = cos(x) * v1[i] + sin(x) * v2[i];
    size_t left = 0;
    if ((s = fm__robust_prepare(p)) != FM_OK || /* p->sample, p->wts: at once when made */
        (s = phi_disc(p, m, T, NULL, p->sample + npix, &left)) != FM_OK)
        return s;
    cl_mem wts = NULL;
    if (left > 0) {
        memcpy(p->sample, p->sample + npix, npix * sizeof(float));
        if ((s = fm__write_weights(p, p->wts, p->sample)) != FM_OK)
            return s;
        wts = p->wts;
    }
    if ((step > 1 || wts) &&
        (s = phi_finish(p, v1, v2, wts, FM_PI / nscan, &x, &evals)) != FM_OK)
        return s;
    if (wts) {
        for (int i = 0; i < 3; ++i)
            T[i] = cos(x) * v1[i] + sin(x) * v2[i];
        if ((s = phi_disc(p, m, T, wts, p->sample + npix, &left)) != FM_OK)
            return s;
        int changed = left == 0;
        for (size_t i = 0; left > 0 && !changed && i < npix; ++i)
            changed = p->sample[npix + i] != p->sample[i];
        if (changed) {
            wts = NULL;
            if (left > 0) {
                memcpy(p->sample, p->sample + npix, npix * sizeof(float));
                if ((s = fm__write_weights(p, p->wts, p->sample)) != FM_OK)
                    return s;
                wts = p->wts;
            }
            if ((s = phi_finish(p, v1, v2, wts, FM_PI / nscan, &x, &evals)) != FM_OK)
                return s;
        }
    }
    for (int i = 0; i < 3; ++i)
        out->T[i] = cos(x) * v1[i] + sin(x) * v2[i];
    out->iterations = evals;
    if (conv)
        out->flags |= FM_FLAG_CONVERGED;
    out->flags |= FM_FLAG_HAS_T;
    *fw = wts;
    return fm__finish_with_rotation(p, m, wts, out);
}
