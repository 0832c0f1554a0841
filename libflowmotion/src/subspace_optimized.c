/* subspace_optimized.c - Earnshaw & Blostein's optimised subspace method
 * ([EB] section 2.7): T is searched on the great circle T(phi) = cos(phi)
 * v1 + sin(phi) v2 (eq. 16) of the two smallest eigenvectors of the
 * constraint matrix D (eq. 5, subspace.c), minimising the ML_2 residual
 * after the best Omega (the given-T solve of [EB] eq. 14, given_t.c), with
 * the eigenvector swapping test of [EB] 4.1 folded into the start.
 *
 * Called by subspace.c (fm__subspace) for FM_METHOD_SUBSPACE_OPTIMIZED;
 * one given-T pass per evaluation on the bound field, nothing allocated.
 * The 1-D minimiser is Brent's (sphere.c). */
#include <math.h>
#include <string.h>

#include "passes.h"

#define FM_PI 3.14159265358979323846

/* the ML_2 residual after the best Omega for T(phi) (eq. 16), on every
 * step-th row; HUGE_VAL where eq. 14 is singular */
static fm_status phi_eval(fm_plan *p, const double v1[3], const double v2[3], double phi,
                          int step, double *E)
{
    double T[3], w[3], n;
    for (int i = 0; i < 3; ++i)
        T[i] = cos(phi) * v1[i] + sin(phi) * v2[i];
    fm_status s = fm__given_t_ex(p, T, 1, 1, 0.0, 0.0, step, NULL, E, w, &n, NULL);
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
    return phi_eval(c->p, c->v1, c->v2, phi, c->step, E);
}

fm_status fm__optimize_phi(fm_plan *p, const fm_moments *m, const double v1[3],
                           const double v2[3], fm_motion *out)
{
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
        if ((s = phi_eval(p, v1, v2, ph, step, &e)) != FM_OK)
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
    if (step > 1) {
        /* full-field finish: Newton steps on phi from parabolas through three
         * values (E is nearly quadratic near its minimum, so one or two steps
         * reach the full-field minimum from the coarse one), each accepted
         * only if it lowers E */
        const double dphi = 1e-3;
        double f0;
        if ((s = phi_eval(p, v1, v2, x, 1, &f0)) != FM_OK)
            return s;
        ++evals;
        for (int it = 0; it < 6; ++it) {
            double fm, fp;
            if ((s = phi_eval(p, v1, v2, x - dphi, 1, &fm)) != FM_OK ||
                (s = phi_eval(p, v1, v2, x + dphi, 1, &fp)) != FM_OK)
                return s;
            evals += 2;
            const double curv = fm - 2 * f0 + fp;
            if (!(curv > 0))
                break;
            double dx = 0.5 * dphi * (fm - fp) / curv;
            if (fabs(dx) > FM_PI / nscan)
                dx = dx > 0 ? FM_PI / nscan : -FM_PI / nscan;
            double fv;
            if ((s = phi_eval(p, v1, v2, x + dx, 1, &fv)) != FM_OK)
                return s;
            ++evals;
            if (!(fv < f0))
                break;
            x += dx;
            f0 = fv;
            if (fabs(dx) < 1e-8)
                break;
        }
    }
    for (int i = 0; i < 3; ++i)
        out->T[i] = cos(x) * v1[i] + sin(x) * v2[i];
    out->iterations = evals;
    if (conv)
        out->flags |= FM_FLAG_CONVERGED;
    out->flags |= FM_FLAG_HAS_T;
    return fm__finish_with_rotation(p, m, out);
}
