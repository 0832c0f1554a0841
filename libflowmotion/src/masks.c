/* masks.c - the subspace constraint masks of the plan ([EB] eq. 2): the
 * coefficients c of the k x k mask (full or separable), their moments and
 * the constraint grid, computed once by fm_plan_create into the plan's own
 * buffer (p->coef). Below the estimators: called by plan.c only. */
#include <lapacke.h>
#include <math.h>
#include <string.h>

#include "internal.h"

/* Coefficients c of [EB] eq. 2. The twisted rotational flow
 * |s|^2 Omega - (s . Omega) s is a quadratic polynomial in (x, y), hence in
 * the pixel offsets (dx, dy) inside a patch, so tau = sum c_j q_j is
 * perpendicular to T for any Omega exactly when c is orthogonal to the six
 * monomials 1, dx, dy, dx^2, dx dy, dy^2 over the patch. We take the centre
 * impulse e_0 and remove its projection onto their span,
 * c = e_0 - P (P^T P)^-1 P^T e_0, then scale to unit sum of squares. Of all
 * admissible masks this one is closest to the centre impulse, i.e. it keeps
 * the constraint as local as the annihilation allows.
 * Separable variant: the same construction in 1-D against 1, dx, dx^2 gives
 * c_x, and c = c_x c_x^T annihilates every quadratic too (each monomial of
 * degree <= 2 has degree <= 2 in dx or in dy alone... and c_x kills both
 * factors' sums). It costs 2k per centre when applied as two 1-D passes.
 * The full mask is the default: at the default S = 8 the constraint pass is
 * a small fraction of the moments pass either way, and the full mask has
 * the larger centre weight (less smoothing of the flow). */
static fm_status project_impulse(int n, int dims, int npoly, const double *P, double *c)
{
    /* P is n x npoly row-major; solve (P^T P) a = P^T e0, c = e0 - P a */
    double A[36] = {0}, b[6] = {0};
    const int centre = n / 2;
    for (int i = 0; i < npoly; ++i) {
        b[i] = P[centre * npoly + i];
        for (int j = 0; j < npoly; ++j) {
            double sum = 0;
            for (int r = 0; r < n; ++r)
                sum += P[r * npoly + i] * P[r * npoly + j];
            A[i * npoly + j] = sum;
        }
    }
    lapack_int info = LAPACKE_dposv(LAPACK_ROW_MAJOR, 'U', npoly, 1, A, npoly, b, 1);
    if (info != 0)
        return fm__fail(FM_ERR_LAPACK, "LAPACKE_dposv failed building the %d-D mask (info=%d)",
                        dims, (int)info);
    double norm = 0;
    for (int r = 0; r < n; ++r) {
        double v = (r == centre) ? 1.0 : 0.0;
        for (int i = 0; i < npoly; ++i)
            v -= P[r * npoly + i] * b[i];
        c[r] = v;
        norm += v * v;
    }
    if (!(norm > 1e-20))
        return fm__fail(FM_ERR_INVALID_ARGUMENT, "mask too small for the quadratic annihilation");
    for (int r = 0; r < n; ++r)
        c[r] /= sqrt(norm);
    return FM_OK;
}

fm_status fm__plan_init_subspace(fm_plan *p)
{
    const int k = p->k, r = k / 2, n = k * k;
    double c[31 * 31] = {0}, P[31 * 31 * 6] = {0};
    fm_status s;
    if (p->options.separable) {
        double cx[31] = {0}, P1[31 * 3] = {0};
        for (int i = 0; i < k; ++i) {
            const double d = (double)(i - r) / r;
            P1[i * 3 + 0] = 1; P1[i * 3 + 1] = d; P1[i * 3 + 2] = d * d;
        }
        if ((s = project_impulse(k, 1, 3, P1, cx)) != FM_OK)
            return s;
        for (int i = 0; i < k; ++i)
            for (int j = 0; j < k; ++j)
                c[i * k + j] = cx[i] * cx[j];
    } else {
        for (int i = 0; i < k; ++i)
            for (int j = 0; j < k; ++j) {
                const double dy = (double)(i - r) / r, dx = (double)(j - r) / r;
                double *row = P + (i * k + j) * 6;
                row[0] = 1; row[1] = dx; row[2] = dy;
                row[3] = dx * dx; row[4] = dx * dy; row[5] = dy * dy;
            }
        if ((s = project_impulse(n, 2, 6, P, c)) != FM_OK)
            return s;
    }
    /* moments of c^2 over the offsets, for the noise covariance (eq. 7) */
    p->coef_mu[0] = p->coef_mu[1] = p->coef_mu2[0] = p->coef_mu2[1] = 0;
    /* stored as k rows of kp = k rounded up to 8, zero padded, for the
     * 8-lane loads of kernels/constraints.cl */
    const int kp = (k + 7) & ~7;
    float cf[31 * 32] = {0};
    for (int i = 0; i < k; ++i)
        for (int j = 0; j < k; ++j) {
            const double w = c[i * k + j] * c[i * k + j];
            p->coef_mu[0] += w * (j - r);
            p->coef_mu[1] += w * (i - r);
            p->coef_mu2[0] += w * (j - r) * (j - r);
            p->coef_mu2[1] += w * (i - r) * (i - r);
            cf[i * kp + j] = (float)c[i * k + j];
        }
    /* centre the grid of constraint centres in the image */
    p->x0 = r + ((p->width - k) - (p->ncx - 1) * p->spacing) / 2;
    p->y0 = r + ((p->height - k) - (p->ncy - 1) * p->spacing) / 2;
    cl_int err = clEnqueueWriteBuffer(p->queue, p->coef, CL_TRUE, 0,
                                      (size_t)k * kp * sizeof(float), cf, 0, NULL, NULL);
    if (err != CL_SUCCESS)
        return fm__fail_cl(err, "uploading the mask coefficients");
    return FM_OK;
}
