/* given_t.c - the given-T solve shared by every estimator that evaluates
 * an objective for a direction T: Omega by [EB] eq. 14, (sum w k k^T)
 * Omega = sum w t k, with the ML_2 weights w = 1 / |A T|^2 ([BH] eq. 17,
 * the flow residual after the best depth), and its residual; the
 * translation-evidence test (is T observable after the best Omega?); and
 * the finish of a T-only estimate (Omega, residual, the depth-sign
 * orientation of [BH] eq. 34 / 73).
 *
 * Each call is one pass over the field bound to the plan (passes.c); the
 * plan's partials scratch is used, nothing is allocated. Not reentrant on
 * one plan (the plan's queue and scratch), as every estimator. */
#include <math.h>
#include <string.h>

#include "passes.h"

int fm__given_t_coarse_step(const fm_plan *p)
{
    int step = p->height / 32;
    return step < 1 ? 1 : step > 8 ? 8 : step;
}

fm_status fm__given_t_ex(fm_plan *p, const double T[3], int ml2, int solve_omega, double c2,
                         double s2, int row_step, cl_mem wts, double *E, double omega[3],
                         double *wsum, double H9[9])
{
    double sum[FM_NGT];
    fm_status s = fm__pass_given_t(p, &p->field, T, ml2, row_step, wts, c2, sum);
    if (s != FM_OK)
        return s;
    double H[9];
    fm__sym3_unpack(sum + 5, H);
    /* the expected weighted noise, sigma^2 sum w |A T|^2 (kernels/given_t.cl) */
    const double noise = s2 * sum[11];
    if (solve_omega) {
        /* [EB] eq. 14: (sum w k k^T) Omega = sum w t k */
        if ((s = fm__solve3(H, sum + 2, omega)) != FM_OK)
            return fm__fail(FM_ERR_DEGENERATE,
                            "the rotation is not determined for T = (%g, %g, %g): the normal "
                            "matrix of eq. 14 is singular", T[0], T[1], T[2]);
        const double e = sum[1] - (sum[2] * omega[0] + sum[3] * omega[1] + sum[4] * omega[2]);
        *E = (s2 > 0 ? e : fmax(e, 0.0)) - noise;
    } else {
        /* translation only: Omega = 0 */
        omega[0] = omega[1] = omega[2] = 0;
        *E = sum[1] - noise;
    }
    *wsum = sum[0];
    if (H9)
        memcpy(H9, H, sizeof H);
    return FM_OK;
}

fm_status fm__given_t(fm_plan *p, const double T[3], int ml2, double *E, double omega[3],
                      double *n_used, double H9[9])
{
    return fm__given_t_ex(p, T, ml2, 1, 0.0, 0.0, 1, NULL, E, omega, n_used, H9);
}

/* Is the translation observable? After the best Omega the flow along A T
 * is what depth explains and the flow across it is noise (kernels/
 * given_t.cl, fm_evidence). If the first is not clearly above the second
 * (or it vanishes: a pure rotation), any T fits about as well as the
 * estimate: flag it rather than report a confident direction. */
fm_status fm__check_translation(fm_plan *p, cl_mem wts, fm_motion *out)
{
    /* every n-th row, keeping at least 64 rows */
    int step = p->height / 64;
    step = step < 1 ? 1 : step > 4 ? 4 : step;
    double sum[FM_NEV];
    fm_status s = fm__pass_evidence(p, &p->field, out->T, out->omega, step, wts, sum);
    if (s != FM_OK)
        return s;
    const double across = sum[1], along = sum[2], total = across + along;
    out->translation_evidence =
        across > 0 ? sqrt(along / across) : (along > 0 ? 1e300 : 0);
    /* along = 0 to rounding (relative to the flow left after the rotation,
     * or to nothing at all) means a pure rotation */
    if (along <= 4 * across || !(along > 1e-20 * total + 1e-300))
        out->flags |= FM_FLAG_WEAK_TRANSLATION;
    return FM_OK;
}

fm_status fm__finish_with_rotation(fm_plan *p, const fm_moments *m, cl_mem wts, fm_motion *out)
{
    double E = 0, n = 0, w[3] = {0, 0, 0}; /* set when s is FM_OK (for gcc -O3's warning) */
    fm_status s = fm__given_t_ex(p, out->T, 1, 1, 0.0, 0.0, 1, wts, &E, w, &n, NULL);
    if (s != FM_OK)
        return s;
    memcpy(out->omega, w, sizeof w);
    out->flags |= FM_FLAG_HAS_OMEGA;
    out->residual = E / fmax(n, 1.0);
    fm__orient(m, out->T, out);
    return fm__check_translation(p, wts, out);
}
