/* subspace.c - the Jepson-Heeger linear subspace methods of Earnshaw &
 * Blostein (1996) section 2: the constraint pass (its masks: masks.c) and
 * the biased, dithered, unbiased (Kanatani) and whitened (MacLean-Jepson)
 * estimators. */
#include <float.h>
#include <math.h>
#include <string.h>

#include "passes.h"

typedef struct {
    double n, D[6], sx, sy, sxx, syy, sxy;
} con_sums;

/* The constraint pass: D = sum tau tau^T ([EB] eq. 5), optionally dithered
 * with standard deviation sigma_d (normalised units). */
static fm_status run_constraints(fm_plan *p, double sigma_d, uint64_t seed, int write_tau,
                                 con_sums *cs)
{
    double sum[FM_NCON];
    fm_status s = fm__pass_constraints(p, &p->field, sigma_d, seed, write_tau, sum);
    if (s != FM_OK)
        return s;
    cs->n = sum[0];
    memcpy(cs->D, sum + 1, sizeof cs->D);
    cs->sx = sum[7]; cs->sy = sum[8]; cs->sxx = sum[9]; cs->syy = sum[10]; cs->sxy = sum[11];
    return FM_OK;
}

/* the normalised centre (x, y) of constraint j, rounded as the kernels'
 * coordinate tables */
static void centre_of(const fm_plan *p, size_t j, double *x, double *y)
{
    const int col = p->x0 + (int)(j % (size_t)p->ncx) * p->spacing;
    const int row = p->y0 + (int)(j / (size_t)p->ncx) * p->spacing;
    *x = (float)((col - p->camera.cx) / p->camera.fx);
    *y = (float)((row - p->camera.cy) / p->camera.fy);
}

/* M = (1/sigma^2) sum_i Sigma_tau_i ([EB] eq. 7 and 11) for isotropic pixel
 * noise sigma: the normalised flow then has variances (sigma/fx)^2 and
 * (sigma/fy)^2, and with q = (v, -u, uy - vx),
 *   Sigma_q = [[s_v^2, 0, -x s_v^2], [0, s_u^2, -y s_u^2],
 *              [-x s_v^2, -y s_u^2, y^2 s_u^2 + x^2 s_v^2]]  (eq. 6),
 * and Sigma_tau_i = sum_j c_j^2 Sigma_q_j. Returned for sigma = 1 pixel. */
static void noise_matrix(const fm_plan *p, const con_sums *cs, double M[9])
{
    const double ifx = 1.0 / p->camera.fx, ify = 1.0 / p->camera.fy;
    const double su2 = ifx * ifx, sv2 = ify * ify;
    const double mx = p->coef_mu[0] * ifx, my = p->coef_mu[1] * ify;
    const double mxx = p->coef_mu2[0] * ifx * ifx, myy = p->coef_mu2[1] * ify * ify;
    const double sumx = cs->sx + cs->n * mx, sumy = cs->sy + cs->n * my;
    const double sumxx = cs->sxx + 2 * mx * cs->sx + cs->n * mxx;
    const double sumyy = cs->syy + 2 * my * cs->sy + cs->n * myy;
    const double packed[6] = {cs->n * sv2, cs->n * su2, su2 * sumyy + sv2 * sumxx,
                              0.0, -su2 * sumy, -sv2 * sumx};
    fm__sym3_unpack(packed, M);
}

/* M^(-1/2) of a symmetric positive definite 3x3 */
static fm_status inv_sqrt(const double M[9], double out[9])
{
    double vals[3], vecs[9];
    fm_status s = fm__sym3_eigen(M, vals, vecs);
    if (s != FM_OK)
        return s;
    if (!(vals[0] > 0))
        return fm__fail(FM_ERR_DEGENERATE, "the constraint noise matrix is not positive definite");
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double sum = 0;
            for (int k = 0; k < 3; ++k)
                sum += vecs[i * 3 + k] * vecs[j * 3 + k] / sqrt(vals[k]);
            out[i * 3 + j] = sum;
        }
    return FM_OK;
}

static void mat3_mul(const double a[9], const double b[9], double c[9])
{
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            c[i * 3 + j] = a[i * 3] * b[j] + a[i * 3 + 1] * b[3 + j] + a[i * 3 + 2] * b[6 + j];
}

/* The whitened matrix M^-1/2 D M^-1/2 (eq. 12) and its eigen-decomposition. */
static fm_status whiten(const double D[9], const double M[9], double Mi[9], double vals[3],
                        double vecs[9])
{
    double tmp[9], W[9];
    fm_status s = inv_sqrt(M, Mi);
    if (s != FM_OK)
        return s;
    mat3_mul(Mi, D, tmp);
    mat3_mul(tmp, Mi, W);
    return fm__sym3_eigen(W, vals, vecs);
}

/* The checks every subspace estimate starts with: enough constraints, and
 * constraint vectors that are not all rounding. */
static fm_status check_constraints(const fm_plan *p, const con_sums *cs, const fm_moments *m,
                                   const double D[9])
{
    if (cs->n < 3)
        return fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS,
                        "%.0f constraint vector(s) from valid %d x %d patches on the S = %d grid; "
                        "the subspace methods need at least 3 (use a smaller spacing or mask, or "
                        "a mask with fewer holes)",
                        cs->n, (int)p->k, (int)p->k, (int)p->spacing);
    /* tau carries only rounding when the flow is quadratic in x, y (zero,
     * purely rotational, or a plane's): compare trace(D) with the energy the
     * constraints would have for flow of the same size without that
     * structure, n_constraints * mean |q|^2 (c has unit sum of squares) */
    const double qscale = cs->n * (m->G[0] + m->G[1] + m->G[2]) / (double)(m->n_valid);
    if (!(D[0] + D[4] + D[8] > 1e-10 * qscale))
        return fm__fail(FM_ERR_DEGENERATE,
                        "every constraint vector is zero: the flow is zero, a pure rotation, or "
                        "that of a plane (quadratic in x, y, which the mask annihilates): the "
                        "subspace methods cannot determine T (bh-general can, up to the "
                        "two-fold ambiguity of a plane)");
    return FM_OK;
}

/* The estimators of [EB] section 2 from D (dithered already for
 * subspace-dithered) and M (eq. 7, for sigma = 1 pixel): T (unit) and the
 * eigen data of the method's matrix. sigma2 in pixels^2 (unbiased). For
 * subspace-optimized, T = v1 of D (the search on the v1-v2 circle follows). */
static fm_status estimator(fm_method method, const double D[9], const double M[9], double sigma2,
                           double T[3], double vals[3], double vecs[9])
{
    fm_status s;
    double Mi[9];
    switch (method) {
    case FM_METHOD_SUBSPACE_BIASED:
    case FM_METHOD_SUBSPACE_OPTIMIZED:
    case FM_METHOD_SUBSPACE_DITHERED:
        s = fm__sym3_eigen(D, vals, vecs);
        break;
    case FM_METHOD_SUBSPACE_UNBIASED: {
        /* Kanatani: D^ = D~ - sum Sigma_tau_i (eq. 10) */
        double Du[9];
        for (int i = 0; i < 9; ++i)
            Du[i] = D[i] - sigma2 * M[i];
        s = fm__sym3_eigen(Du, vals, vecs);
        break;
    }
    case FM_METHOD_SUBSPACE_WHITENED:
        s = whiten(D, M, Mi, vals, vecs);
        break;
    default:
        return fm__fail(FM_ERR_UNKNOWN_METHOD, "not a subspace method: %d", (int)method);
    }
    if (s != FM_OK)
        return s;
    T[0] = vecs[0]; T[1] = vecs[3]; T[2] = vecs[6];
    if (method == FM_METHOD_SUBSPACE_WHITENED) {
        /* back to the original frame, T^ = M^-1/2 T~ (eq. 13), renormalised */
        const double t[3] = {T[0], T[1], T[2]};
        for (int i = 0; i < 3; ++i)
            T[i] = Mi[i * 3] * t[0] + Mi[i * 3 + 1] * t[1] + Mi[i * 3 + 2] * t[2];
        const double n = sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2]);
        for (int i = 0; i < 3; ++i)
            T[i] /= n;
    }
    return FM_OK;
}

/* M_j of one constraint centred at (x, y) (eq. 6-7, sigma = 1 pixel), as
 * noise_matrix for a single centre */
static void noise_matrix_at(const fm_plan *p, double x, double y, double M[9])
{
    con_sums one = {1, {0, 0, 0, 0, 0, 0}, x, y, x * x, y * y, x * y};
    noise_matrix(p, &one, M);
}

static double quad3(const double M[9], const double T[3])
{
    double s = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            s += T[i] * M[i * 3 + j] * T[j];
    return s;
}

/* Constraint j's residual for T normalised by its noise, tau_j . T /
 * sqrt(T^T M_j T) (pixels for a flow noise of one pixel), with M_j (eq. 7,
 * at its centre) and T^T M_j T for the callers that also need them. */
static double con_residual(const fm_plan *p, size_t j, const double T[3], double Mj[9],
                           double *tmj)
{
    const float *t = p->tau_host + 4 * j;
    double x, y;
    centre_of(p, j, &x, &y);
    noise_matrix_at(p, x, y, Mj);
    *tmj = quad3(Mj, T);
    return (t[0] * T[0] + t[1] * T[1] + t[2] * T[2]) / sqrt(*tmj);
}

/* con_residual's value alone, from the plan's table of the noise matrices
 * (filled here on first use: they depend on the plan's geometry only). The
 * same operations in the same order as quad3 of noise_matrix_at, less the
 * products with its zero entries 01 and 10, so the same bits; the least-
 * median search over the constraints (200 directions x every constraint)
 * was a quarter of a robust subspace estimate's time building the matrix
 * again for each. */
static double con_residual_r(fm_plan *p, size_t j, const double T[3])
{
    if (!p->con_noise_ready) {
        for (size_t c = 0; c < (size_t)p->ncx * p->ncy; ++c) {
            double x, y, M[9];
            centre_of(p, c, &x, &y);
            noise_matrix_at(p, x, y, M);
            double *e = p->con_noise + 5 * c;
            e[0] = M[0]; e[1] = M[2]; e[2] = M[4]; e[3] = M[5]; e[4] = M[8];
        }
        p->con_noise_ready = 1;
    }
    const double *e = p->con_noise + 5 * j;
    double q = 0;
    q += T[0] * e[0] * T[0];
    q += T[0] * e[1] * T[2];
    q += T[1] * e[2] * T[1];
    q += T[1] * e[3] * T[2];
    q += T[2] * e[1] * T[0];
    q += T[2] * e[3] * T[1];
    q += T[2] * e[4] * T[2];
    const float *t = p->tau_host + 4 * j;
    return (t[0] * T[0] + t[1] * T[1] + t[2] * T[2]) / sqrt(q);
}

/* ---- the block check of a constraint covariance (issue 11) -------------
 * The covariances below assume the constraint errors are noise with the
 * variance of eq. 7, correlated only between neighbours (kappa_c). On
 * estimated flow they are not: a smoothness term spreads one flow error over
 * many patches, and a scene part that is not rigid (Yosemite's clouds)
 * biases a whole region, so the model covariance can be 5-10 times too small
 * (Yosemite, full frame: subspace-whitened 7-20 deg off at T_sigma 1-3 deg).
 * The check compares it with the delete-a-block jackknife of the same
 * estimating equation: the constraint grid is cut into (at most) 4 x 4
 * blocks b, block b's share of the equation's left-hand side is its score
 * s_b (the scores sum to zero at the estimate), and deleting block b moves
 * T by A^-1 s_b to first order, so the jackknife covariance is
 *   C_jk = g / (g - 1) A^-1 (sum_b s_b s_b^T) A^-T   (g non-empty blocks),
 * the cluster-robust sandwich with blocks as clusters. It needs no noise
 * model but has only g - 1 degrees of freedom, too few to replace the model
 * covariance (C): where the model holds, tr(C^-1 C_jk) is about chi-square
 * with 2 (g - 1) degrees of freedom over g - 1 (one over g - 1 for the
 * scalar of subspace-optimized). Above its 0.999 quantile the model is
 * refuted and the covariance reported is the larger of the two along every
 * direction (C^1/2 max(I, C^-1/2 C_jk C^-1/2) C^1/2), so the false alarms
 * (0.1%) leave the calibration of the model covariance as it was. */
#define FM_BLOCK_SIDE 4
#define FM_BLOCKS (FM_BLOCK_SIDE * FM_BLOCK_SIDE)

static int block_of(const fm_plan *p, size_t j)
{
    const int bx = p->ncx < FM_BLOCK_SIDE ? p->ncx : FM_BLOCK_SIDE;
    const int by = p->ncy < FM_BLOCK_SIDE ? p->ncy : FM_BLOCK_SIDE;
    const int64_t ix = (int64_t)(j % (size_t)p->ncx) * bx / p->ncx;
    const int64_t iy = (int64_t)(j / (size_t)p->ncx) * by / p->ncy;
    return (int)(iy * FM_BLOCK_SIDE + ix);
}

/* the 0.999 quantile of chi-square with k degrees of freedom over k (Wilson
 * and Hilferty's cube-root normal approximation, within 1% for k >= 3) */
static double chi2_999_over_k(int k)
{
    const double a = 2.0 / (9.0 * k), z = 3.0902; /* Phi^-1(0.999) */
    const double c = 1 - a + z * sqrt(a);
    return c * c * c;
}

/* C (2 x 2, positive definite) <- C^1/2 max(I, C^-1/2 J C^-1/2) C^1/2 with
 * the Cholesky factor for C^1/2; returns tr(C^-1 J) / 2 */
static double cover_2x2(double C[4], const double J[4])
{
    const double l00 = sqrt(C[0]), l10 = C[2] / l00, l11 = sqrt(C[3] - l10 * l10);
    /* B = L^-1 J L^-T */
    const double a = J[0] / l00, b = (J[2] - l10 * a) / l11; /* L^-1 J's column 0 */
    const double c = J[1] / l00, d = (J[3] - l10 * c) / l11; /* column 1 */
    const double B00 = a / l00, B01 = (c - l10 * B00) / l11;
    const double B11 = (d - l10 * (b / l00)) / l11;
    const double ratio = 0.5 * (B00 + B11);
    /* eigen-decomposition of the symmetric B, eigenvalues floored at one */
    const double h = 0.5 * (B00 - B11), r = sqrt(h * h + B01 * B01);
    const double m1 = fmax(ratio + r, 1.0), m2 = fmax(ratio - r, 1.0);
    const double th = 0.5 * atan2(2 * B01, B00 - B11), cs = cos(th), sn = sin(th);
    const double P00 = m1 * cs * cs + m2 * sn * sn, P11 = m1 * sn * sn + m2 * cs * cs;
    const double P01 = (m1 - m2) * cs * sn;
    /* C = L P L^T */
    C[0] = l00 * l00 * P00;
    C[1] = C[2] = l00 * (l10 * P00 + l11 * P01);
    C[3] = l10 * l10 * P00 + 2 * l10 * l11 * P01 + l11 * l11 * P11;
    return ratio;
}

/* out = scale A M A (2 x 2, A symmetric), exactly symmetric */
static void congruence_2x2(const double A[4], const double M[4], double scale, double out[4])
{
    double tmp[4];
    for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 2; ++b)
            tmp[a * 2 + b] = A[a * 2] * M[b] + A[a * 2 + 1] * M[2 + b];
    for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 2; ++b)
            out[a * 2 + b] = scale * (tmp[a * 2] * A[b] + tmp[a * 2 + 1] * A[2 + b]);
    out[1] = out[2] = 0.5 * (out[1] + out[2]);
}

/* ---- the covariance of T at the constraint level ([EB] section 3) --------
 * The estimators solve (D~ - lambda M') T = 0 with D~ = D - c M (c = sigma^2
 * for subspace-unbiased with a known sigma, else 0) and M' = I (biased,
 * dithered, unbiased with a known sigma) or M (whitened, and unbiased with
 * sigma estimated as the whitened matrix's smallest eigenvalue, which is
 * then the same estimator). Perturbing D~ by Delta D with T -> T + E dt (E =
 * the tangent basis, 3 x 2) and eliminating d lambda (T^T (D~ - lambda M')
 * = 0) gives, to first order,
 *   A2 dt = -Q (Delta D) T,  A2 = E^T (D~ - lambda M') E,
 *   Q = E^T (I - M' T T^T / (T^T M' T)),
 * the generalised form of [EB] eq. 28-31. (Delta D) T = sum_j tau_j
 * (Delta tau_j . T) + ..., with Var(Delta tau_j . T) = sigma^2 T^T M_j T
 * (eq. 7), so its covariance is S = sigma^2 sum_j w_j^2 (T^T M_j T) tau_j
 * tau_j^T (w_j = 1, or the robust weights), sigma^2 estimated from the
 * normalised residuals r_j = tau_j . T / sqrt(T^T M_j T) as sum w r^2 /
 * (sum w - 2); Q removes the mean sigma^2 M T of (Delta D) T for the
 * antibiased methods. (The per-constraint HC0 form sum (tau_j . T)^2 tau_j
 * tau_j^T covered only 90.6-93.8% of the 95% cones with the ~120
 * constraints of a 96 x 96 field: too few terms for a sandwich's meat.)
 * Cov(dt) = kappa_c A2^-1 Q S Q^T A2^-1, kappa_c the correlation inflation
 * of the r_j on the grid of centres (constraints of overlapping patches, S
 * < k, or of smooth flow errors are correlated). Omega (eq. 14 for this T)
 * then gets its own covariance plus G Ctt G^T (covariance.c). wc:
 * per-constraint weights or NULL. */
static fm_status subspace_covariance(fm_plan *p, fm_method method, const double D[9],
                                     const double M[9], double sigma2, int sigma_known,
                                     const float *wc, fm_motion *out)
{
    const double *T = out->T;
    double e1[3], e2[3], Mp[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, Dt[9];
    fm__tangent_basis(T, e1, e2);
    const int whitened = method == FM_METHOD_SUBSPACE_WHITENED ||
                         (method == FM_METHOD_SUBSPACE_UNBIASED && !sigma_known);
    const double c = method == FM_METHOD_SUBSPACE_UNBIASED && sigma_known ? sigma2 : 0;
    for (int i = 0; i < 9; ++i) {
        Dt[i] = D[i] - c * M[i];
        if (whitened)
            Mp[i] = M[i];
    }
    const double tmt = quad3(Mp, T), lambda = quad3(Dt, T) / tmt;
    const double *E[2] = {e1, e2};
    double A2[4], Q[2][3], MT[3];
    for (int i = 0; i < 3; ++i)
        MT[i] = Mp[i * 3] * T[0] + Mp[i * 3 + 1] * T[1] + Mp[i * 3 + 2] * T[2];
    for (int a = 0; a < 2; ++a) {
        for (int b = 0; b < 2; ++b) {
            double v = 0;
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j)
                    v += E[a][i] * (Dt[i * 3 + j] - lambda * Mp[i * 3 + j]) * E[b][j];
            A2[a * 2 + b] = v;
        }
        const double em = E[a][0] * MT[0] + E[a][1] * MT[1] + E[a][2] * MT[2];
        for (int i = 0; i < 3; ++i)
            Q[a][i] = E[a][i] - em * T[i] / tmt;
    }
    /* S / sigma^2, the noise variance of the normalised residuals and their
     * grid (for kappa_c) */
    const size_t nc = (size_t)p->ncx * p->ncy;
    double S[9] = {0}, n = 0, sw = 0, swr2 = 0;
    /* the blocks' scores (D~_b - lambda M'_b) T, M'_b = 0 for M' = I */
    double sb[FM_BLOCKS][3] = {{0}};
    int nb[FM_BLOCKS] = {0};
    const double lw = whitened ? lambda : 0;
    for (size_t j = 0; j < nc; ++j) {
        const float *t = p->tau_host + 4 * j;
        const double w = wc ? wc[j] : 1.0;
        if (!(t[3] > 0) || !(w > 0)) {
            p->con_r[j] = NAN;
            continue;
        }
        const double tau[3] = {t[0], t[1], t[2]};
        double Mj[9], tmj;
        const double rn = con_residual(p, j, T, Mj, &tmj);
        p->con_r[j] = (float)(sqrt(w) * rn);
        const double f = w * w * tmj;
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b)
                S[a * 3 + b] += f * tau[a] * tau[b];
        n += 1;
        sw += w;
        swr2 += w * rn * rn;
        const int b = block_of(p, j);
        const double tt = tau[0] * T[0] + tau[1] * T[1] + tau[2] * T[2];
        for (int a = 0; a < 3; ++a) {
            const double mt = Mj[a * 3] * T[0] + Mj[a * 3 + 1] * T[1] + Mj[a * 3 + 2] * T[2];
            sb[b][a] += w * (tau[a] * tt - (c + lw) * mt);
        }
        nb[b] += 1;
    }
    /* sigma^2 (pixels^2) from the normalised residuals, two degrees of freedom
     * for T */
    const double sigma_c2 = sw > 2 ? swr2 / (sw - 2) : 0;
    for (int i = 0; i < 9; ++i)
        S[i] *= sigma_c2;
    double lag[FM_NLAGROW];
    fm__lag_sums_host(p->con_r, p->ncx, p->ncy, lag);
    const double kappa_c = fm__kappa_from_lags(lag);
    double kappa_r = kappa_c; /* reported: times the block check's ratio if it fires */
    /* Ctt = scale A2^-1 (Q S Q^T) A2^-1 */
    double QSQ[4];
    for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 2; ++b) {
            double v = 0;
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j)
                    v += Q[a][i] * S[i * 3 + j] * Q[b][j];
            QSQ[a * 2 + b] = v;
        }
    const double det = A2[0] * A2[3] - A2[1] * A2[2];
    const double *Ctt_p = NULL;
    double Ctt[4];
    if (n > 2 && A2[0] > 0 && A2[3] > 0 && det > 1e-12 * A2[0] * A2[3]) {
        const double Ai[4] = {A2[3] / det, -A2[1] / det, -A2[2] / det, A2[0] / det};
        congruence_2x2(Ai, QSQ, kappa_c, Ctt);
        Ctt_p = Ctt;
        /* the block check: J = g / (g - 1) A2^-1 (sum Q s_b s_b^T Q^T) A2^-1 */
        double Sb[4] = {0};
        int g = 0;
        for (int b = 0; b < FM_BLOCKS; ++b) {
            if (!nb[b])
                continue;
            double q[2];
            for (int a = 0; a < 2; ++a)
                q[a] = Q[a][0] * sb[b][0] + Q[a][1] * sb[b][1] + Q[a][2] * sb[b][2];
            Sb[0] += q[0] * q[0]; Sb[1] += q[0] * q[1]; Sb[3] += q[1] * q[1];
            ++g;
        }
        Sb[2] = Sb[1];
        if (g >= 4 && Ctt[0] > 0 && Ctt[0] * Ctt[3] > Ctt[1] * Ctt[1]) {
            double J[4];
            congruence_2x2(Ai, Sb, g / (g - 1.0), J);
            double Cc[4] = {Ctt[0], Ctt[1], Ctt[2], Ctt[3]};
            const double ratio = cover_2x2(Cc, J);
            if (ratio > chi2_999_over_k(2 * (g - 1))) {
                memcpy(Ctt, Cc, sizeof Cc);
                kappa_r = kappa_c * ratio;
            }
        }
    }
    /* pixel level: Omega by eq. 14 for this T, its covariance, sigma_px */
    return fm__covariance_given_t_block(p, NULL, Ctt_p, kappa_r, out);
}

/* subspace-optimized: T = cos(phi) v1 + sin(phi) v2 lies in the plane of
 * the two smallest eigenvectors of D, whose normal v3 tilts with the noise:
 * to first order ([EB] eq. 28-29 for the largest eigenvector) dv3 =
 * sum_{k=1,2} v_k (v_k^T dD v3) / (lambda3 - lambda_k), and T, held in the
 * plane, moves out of it by o = -T . dv3 = g^T (dD) v3, g = -(cos(phi) v1 /
 * (lambda3 - lambda1) + sin(phi) v2 / (lambda3 - lambda2)). With (dD) v3 =
 * sum_j w_j (dtau_j (tau_j . v3) + tau_j (dtau_j . v3)) and Cov(dtau_j) =
 * sigma^2 M_j: Var(o) = kappa_c sigma^2 sum_j w_j^2 h_j^T M_j h_j, h_j =
 * (tau_j . v3) g + (g . tau_j) v3 (sigma^2 and kappa_c as in
 * subspace_covariance). The in-plane part is ML_2's (covariance.c). */
static fm_status optimized_covariance(fm_plan *p, const double vals[3], const double vecs[9],
                                      const float *wc, cl_mem fw, fm_motion *out)
{
    const double *T = out->T;
    const double v1[3] = {vecs[0], vecs[3], vecs[6]}, v2[3] = {vecs[1], vecs[4], vecs[7]};
    const double v3[3] = {vecs[2], vecs[5], vecs[8]};
    const double c = T[0] * v1[0] + T[1] * v1[1] + T[2] * v1[2];
    const double sn = T[0] * v2[0] + T[1] * v2[1] + T[2] * v2[2];
    const double d1 = vals[2] - vals[0], d2 = vals[2] - vals[1];
    double var_o = NAN;
    if (d1 > 0 && d2 > 0) {
        double g[3];
        for (int i = 0; i < 3; ++i)
            g[i] = -(c * v1[i] / d1 + sn * v2[i] / d2);
        const size_t nc = (size_t)p->ncx * p->ncy;
        double sum = 0, sw = 0, swr2 = 0, ob[FM_BLOCKS] = {0};
        int nb[FM_BLOCKS] = {0};
        for (size_t j = 0; j < nc; ++j) {
            const float *t = p->tau_host + 4 * j;
            const double w = wc ? wc[j] : 1.0;
            if (!(t[3] > 0) || !(w > 0)) {
                p->con_r[j] = NAN;
                continue;
            }
            const double tau[3] = {t[0], t[1], t[2]};
            double Mj[9], tmj;
            const double r = con_residual(p, j, T, Mj, &tmj);
            p->con_r[j] = (float)(sqrt(w) * r);
            sw += w;
            swr2 += w * r * r;
            const double tv = tau[0] * v3[0] + tau[1] * v3[1] + tau[2] * v3[2];
            const double tg = tau[0] * g[0] + tau[1] * g[1] + tau[2] * g[2];
            const double h[3] = {tv * g[0] + tg * v3[0], tv * g[1] + tg * v3[1],
                                 tv * g[2] + tg * v3[2]};
            sum += w * w * quad3(Mj, h);
            /* block score g^T D_b v3 (the block check) */
            const int b = block_of(p, j);
            ob[b] += w * tg * tv;
            nb[b] += 1;
        }
        double lag[FM_NLAGROW];
        fm__lag_sums_host(p->con_r, p->ncx, p->ncy, lag);
        if (sw > 2)
            var_o = fm__kappa_from_lags(lag) * swr2 / (sw - 2) * sum;
        /* the block check, as subspace_covariance's: J = g / (g - 1) sum o_b^2 */
        double so = 0;
        int ng = 0;
        for (int b = 0; b < FM_BLOCKS; ++b)
            if (nb[b]) {
                so += ob[b] * ob[b];
                ++ng;
            }
        const double J = ng >= 4 ? ng / (ng - 1.0) * so : 0;
        if (var_o > 0 && J > var_o * chi2_999_over_k(ng - 1))
            var_o = J;
    }
    return fm__covariance_in_plane(p, v3, var_o, fw, out);
}

/* ---- the pixel-level check of a constraint estimate (issue 11) ---------
 * The constraint methods see the flow through the tau_j of patches. On
 * estimated flow, which a smoothness term blurs across depth edges (the
 * very parallax the tau_j measure), they can land 10-30 degrees from the
 * truth while their covariance (section 3) reports a few degrees (Yosemite
 * ground, Horn-Schunck flow: subspace-biased 15.2 deg off, T_sigma 0.8), a
 * confident wrong answer. The check compares the estimate with what the
 * pixels say near it, like a Hausman test: the pixel fit T_px is refined
 * from T (pixel_fit: three rounds of Tukey weights from the ML_2 residuals,
 * across A T, positive depth only, at the robust scale (robust.c), each
 * followed by the weighted ML_2 refinement ([BH] ML_2, Omega as in [EB]
 * eq. 14) on every n-th row; then one Gauss-Newton step on the whole
 * field), with its sandwich covariance C_px (covariance.c), and
 *   pixel_check = d^T (C + C_px)^-1 d,   d = T_px's gnomonic coordinates
 *   in T's tangent plane, C the estimate's own T block.
 * If both estimate the same T, d is zero-mean with Cov(d) = C + C_px -
 * 2 Cov(T, T_px) <= C + C_px (the errors of two estimates from the same
 * data are positively correlated), so pixel_check is at most chi-square
 * with 2 degrees of freedom: its 1e-4 quantile, 18.42, bounds the false
 * alarms. Above it FM_FLAG_INCONSISTENT is set and the pixel fit becomes
 * alternatives[0], delta = (E_px - E) / (kappa sigma^2) in ML_2 units
 * (negative: it fits the pixels better). (A single Gauss-Newton step from
 * T alone was tried and has no power: the Tukey weights at a wrong T keep
 * the pixels that agree with it, and the step stays small.) Measured:
 * seeded 64 x 64 scenes with i.i.d. Gaussian / Laplace noise of 1-10%
 * (1,200 trials per method), no alarm for subspace-whitened / -optimized
 * (medians 0.6-1.6, largest 17.6), and for subspace-biased only where its
 * bias is real (30 deg off the axis at 5-10% noise); on Yosemite's
 * ground (Horn-Schunck flow) 127-2,927, alternatives 0.2-0.3 deg from the
 * truth. (On the full frame, where the block check above widens the
 * estimate's own cone 3-10 times, it fires on 1-4 of the 13 pairs.)
 * Costs the refinement on every call (35-90 ms at 320 x 240 / 640 x 480);
 * off with the plan option pixel_check = 0. The field is bound; m its
 * moments. */
#define FM_PIXEL_CHECK_LIMIT 18.42
/* the subspace methods' covariance is computed when reported (option
 * covariance) or needed by the pixel check */
static int wants_covariance(const fm_plan *p)
{
    return p->options.covariance || p->options.pixel_check;
}

static fm_status pixel_fit(fm_plan *p, const fm_motion *out, fm_alternative *a);
static fm_status pixel_weights(fm_plan *p, const double T[3], const double omega[3])
{
    fm_status s = fm__residuals(p, T, omega, FM_RES_DEPTH_POSITIVE);
    if (s != FM_OK)
        return s;
    const double sc = fm__robust_scale(p, FM_RES_DEPTH_POSITIVE, NULL);
    return fm__weights(p, FM_ROBUST_TUKEY, fm__loss_constant(FM_ROBUST_TUKEY) * sc);
}

static fm_status pixel_check(fm_plan *p, const fm_moments *m, fm_motion *out)
{
    out->pixel_check = 0;
    if (!p->options.pixel_check || !(out->flags & FM_FLAG_HAS_T) || !(out->T_sigma_deg > 0))
        return FM_OK;
    fm_status s = fm__robust_prepare(p);
    if (s != FM_OK)
        return s;
    fm__set_scale_floor(p, m);
    fm_alternative a;
    if ((s = pixel_fit(p, out, &a)) != FM_OK)
        return s == FM_ERR_DEGENERATE ? FM_OK : s;
    /* d: the pixel fit's gnomonic coordinates in T's tangent plane (T's
     * basis, out->tangent); C_px rotated into it, R_ab = e_a . f_b */
    const double *T = out->T, *e[2] = {out->tangent, out->tangent + 3};
    const double *f[2] = {a.tangent, a.tangent + 3};
    const double dt = a.T[0] * T[0] + a.T[1] * T[1] + a.T[2] * T[2];
    const double den = fmax(dt, 0.05); /* beyond 87 degrees: inconsistent on any scale */
    double d[2], R[4];
    for (int i = 0; i < 2; ++i) {
        d[i] = (a.T[0] * e[i][0] + a.T[1] * e[i][1] + a.T[2] * e[i][2]) / den;
        for (int j = 0; j < 2; ++j)
            R[i * 2 + j] = e[i][0] * f[j][0] + e[i][1] * f[j][1] + e[i][2] * f[j][2];
    }
    const double Cp[4] = {a.cov[0], a.cov[1], a.cov[5], a.cov[6]};
    double C[4];
    for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 2; ++j) {
            double v = 0;
            for (int k = 0; k < 2; ++k)
                for (int l = 0; l < 2; ++l)
                    v += R[i * 2 + k] * Cp[k * 2 + l] * R[j * 2 + l];
            C[i * 2 + j] = v + out->cov[i * 5 + j];
        }
    const double det = C[0] * C[3] - C[1] * C[2];
    if (!(det > 0) || !(C[0] > 0))
        return FM_OK;
    const double stat =
        (C[3] * d[0] * d[0] - (C[1] + C[2]) * d[0] * d[1] + C[0] * d[1] * d[1]) / det;
    out->pixel_check = stat;
    if (stat > FM_PIXEL_CHECK_LIMIT) {
        out->flags |= FM_FLAG_INCONSISTENT;
        out->alternatives[0] = a;
        out->n_alternatives = 1;
    }
    return FM_OK;
}

/* the pixel fit refined from out->T: three rounds of Tukey weights and the
 * weighted ML_2 refinement (general.c), its covariance and delta */
static fm_status pixel_fit(fm_plan *p, const fm_motion *out, fm_alternative *a)
{
    fm_motion px;
    memset(&px, 0, sizeof px);
    memcpy(px.T, out->T, sizeof px.T);
    memcpy(px.omega, out->omega, sizeof px.omega);
    double E = 0, n = 0, Es = 0, ws[3];
    fm_status s = FM_OK;
    /* the coarse rows: those of the searches (given_t.c), but on tall fields
     * only about 64 of them (1080 rows: every 16th, not every 8th): this fit
     * only starts the Gauss-Newton step on the whole field below */
    const int gs = fm__given_t_coarse_step(p), tall = p->height / 64;
    const int cstep = tall > gs ? tall : gs;
    for (int round = 0; round < 3 && s == FM_OK; ++round) {
        int evals = 0, conv = 0;
        /* on every n-th row only (the coarse objective, given_t.c) */
        if ((s = pixel_weights(p, px.T, px.omega)) != FM_OK ||
            (s = fm__ml2_refine_step(p, p->wts, 1, 0.0, 0.0, 2, cstep, px.T, &E, &evals,
                                     &conv)) != FM_OK)
            break;
        /* Omega for the next round's weights, from the same rows */
        s = fm__given_t_ex(p, px.T, 1, 1, 0.0, 0.0, cstep, p->wts, &E, px.omega, &n, NULL);
    }
    /* then one Gauss-Newton step on the whole field (from so near the
     * minimum it lands on it to second order) */
    double step[5], e1[3], e2[3];
    int ok = 0;
    if (s == FM_OK && (s = pixel_weights(p, px.T, px.omega)) == FM_OK)
        s = fm__gauss_newton_step(p, FM_OBJ_ML2, 0, px.T, px.omega, p->wts, step, NULL, NULL,
                                   &ok);
    if (s == FM_OK && ok && fabs(step[0]) + fabs(step[1]) < 0.1) {
        fm__tangent_basis(px.T, e1, e2);
        double nn = 0;
        for (int i = 0; i < 3; ++i) {
            px.T[i] += step[0] * e1[i] + step[1] * e2[i];
            px.omega[i] += step[2 + i];
            nn += px.T[i] * px.T[i];
        }
        for (int i = 0; i < 3; ++i)
            px.T[i] /= sqrt(nn);
        s = fm__given_t_ex(p, px.T, 1, 1, 0.0, 0.0, 1, p->wts, &E, px.omega, &n, NULL);
    }
    /* the estimate's own fit on the same weights, for delta */
    if (s == FM_OK)
        s = fm__given_t_ex(p, out->T, 1, 1, 0.0, 0.0, 1, p->wts, &Es, ws, &n, NULL);
    /* T and -T are one direction: report the one nearer the estimate's */
    const double dt = px.T[0] * out->T[0] + px.T[1] * out->T[1] + px.T[2] * out->T[2];
    if (dt < 0)
        for (int i = 0; i < 3; ++i)
            px.T[i] = -px.T[i];
    if (s == FM_OK)
        s = fm__covariance(p, FM_OBJ_ML2, p->wts, &px);
    if (s != FM_OK)
        return s;
    memset(a, 0, sizeof *a);
    a->model = FM_MODEL_GENERAL;
    memcpy(a->T, px.T, sizeof a->T);
    memcpy(a->omega, px.omega, sizeof a->omega);
    memcpy(a->cov, px.cov, sizeof a->cov);
    memcpy(a->tangent, px.tangent, sizeof a->tangent);
    a->residual = E / fmax(n, 1.0);
    const double s2 = px.sigma_px * px.sigma_px / (p->camera.fx * p->camera.fy);
    a->delta = s2 > 0 ? (E - Es) / (fmax(px.kappa, 1.0) * s2) : 0;
    return FM_OK;
}

fm_status fm__subspace(fm_plan *p, fm_method method, const fm_moments *m, fm_motion *out)
{
    con_sums cs;
    fm_status s = run_constraints(p, 0.0, 0, 1, &cs);
    if (s != FM_OK)
        return s;
    out->n_constraints = (int64_t)llround(cs.n);
    double D[9], M1[9], vals[3], vecs[9], Mi[9];
    fm__sym3_unpack(cs.D, D);
    if ((s = check_constraints(p, &cs, m, D)) != FM_OK)
        return s;
    noise_matrix(p, &cs, M1);
    /* noise variance in pixels^2 from the data, when the caller gave none:
     * E[whitened D] = M^-1/2 D M^-1/2 + sigma^2 I and the first term has a
     * zero eigenvalue (along M^1/2 T), so sigma^2 is estimated by the
     * smallest eigenvalue of the whitened matrix. */
    const int sigma_known = p->options.sigma_n > 0;
    double sigma2 = sigma_known ? p->options.sigma_n * p->options.sigma_n : -1;
    double wvals[3], wvecs[9];
    if ((s = whiten(D, M1, Mi, wvals, wvecs)) != FM_OK)
        return s;
    if (sigma2 < 0)
        sigma2 = fmax(wvals[0], 0.0);
    out->sigma_n = sqrt(sigma2);
    if (method == FM_METHOD_SUBSPACE_DITHERED) {
        /* dither along s_i with the flow noise level (in normalised units),
         * which makes the flattened noise ellipsoid of tau_i (eq. 7: almost no
         * variance along s_i) roughly spherical, E[D] ~ D + kappa I (eq. 8) */
        const double sd = sqrt(sigma2) / sqrt(p->camera.fx * p->camera.fy);
        /* The dithering noise is a function of the seed and of the data (a
         * hash of the undithered D): identical inputs give identical results,
         * and independent noisy fields get independent dithers, so that a
         * mean over trials averages the dithering out as the paper assumes. */
        uint64_t h = p->options.seed ^ 0x9E3779B97F4A7C15ull;
        for (int i = 0; i < 6; ++i) {
            uint64_t bits;
            memcpy(&bits, &cs.D[i], sizeof bits);
            h = (h ^ bits) * 0x100000001B3ull;
            h ^= h >> 29;
        }
        if ((s = run_constraints(p, sd, h, 1, &cs)) != FM_OK)
            return s;
        fm__sym3_unpack(cs.D, D);
    }
    double T[3];
    if ((s = estimator(method, D, M1, sigma2, T, vals, vecs)) != FM_OK)
        return s;
    memcpy(out->eigenvalues, vals, sizeof vals);
    memcpy(out->eigenvectors, vecs, sizeof vecs);
    out->condition = fm__condition(vals);
    if (vals[1] - vals[0] <= 32 * FLT_EPSILON * fabs(vals[2]))
        out->flags |= FM_FLAG_AMBIGUOUS;
    if (method == FM_METHOD_SUBSPACE_OPTIMIZED) {
        const double v2[3] = {vecs[1], vecs[4], vecs[7]};
        cl_mem fw = NULL;
        if ((s = fm__optimize_phi(p, m, T, v2, out, &fw)) != FM_OK)
            return s;
        if (!wants_covariance(p))
            fm__covariance_skipped(out);
        else if ((s = optimized_covariance(p, vals, vecs, NULL, fw, out)) != FM_OK)
            return s;
        return pixel_check(p, m, out);
    }
    memcpy(out->T, T, sizeof T);
    out->flags |= FM_FLAG_HAS_T;
    if ((s = fm__finish_with_rotation(p, m, NULL, out)) != FM_OK)
        return s;
    if (!wants_covariance(p))
        fm__covariance_skipped(out);
    else if ((s = subspace_covariance(p, method, D, M1, sigma2, sigma_known, NULL, out)) !=
             FM_OK)
        return s;
    return pixel_check(p, m, out);
}

/* ---- robust subspace estimation (issue 11 item 4) ------------------------
 * Reweighting pixels cannot make a constraint method robust (a patch that
 * straddles a moving object is wrong whatever its pixels' weights), so the
 * constraint vectors themselves are reweighted: by the M-estimator weight of
 * the normalised residual r_j = tau_j . T / sqrt(T^T M_j T) (tau_j . T is
 * the constraint's error, of variance sigma^2 T^T M_j T for pixel noise
 * sigma: r_j is in pixels), with the scale 1.4826 median |r_j|, then D_w =
 * sum w_j tau_j tau_j^T and M_w = sum w_j M_j go through the method's
 * estimator and the weights are recomputed from its T, until T settles. The
 * start is the better (smaller median |r_j|) of the robust general fit's T
 * (robust.c) and a least-median search over pairs of constraints. A Tukey
 * pass comes first for Cauchy and Huber, and the constraints it rejects stay
 * rejected: Huber's weights never reach zero, and as the influence of a
 * constraint grows with |tau_j| (its leverage) as well as with its residual,
 * the outlying patches of a region that moves on its own (large tau) pulled
 * Huber 40-95 degrees away even from Tukey's answer; among Tukey's inliers
 * the chosen loss only reweights. */
static double loss_weight(fm_robust loss, double t)
{
    /* t = |r| / (c scale), c for 95% efficiency under Gaussian noise
     * (robust.c's constants: Cauchy 2.3849, Huber 1.345, Tukey 4.6851) */
    switch (loss) {
    case FM_ROBUST_CAUCHY: return 1 / (1 + t * t);
    case FM_ROBUST_HUBER: return t <= 1 ? 1 : 1 / t;
    default: return t < 1 ? (1 - t * t) * (1 - t * t) : 0;
    }
}

static double loss_c(fm_robust loss)
{
    return loss == FM_ROBUST_CAUCHY ? 2.3849 : loss == FM_ROBUST_HUBER ? 1.345 : 4.6851;
}

/* Add constraint j (p->tau_host) with weight w to the sums c: D and the
 * moments of the centres of eq. 7's noise matrix. */
static void con_sums_add(const fm_plan *p, size_t j, double w, con_sums *c)
{
    const float *t = p->tau_host + 4 * j;
    double x, y;
    centre_of(p, j, &x, &y);
    const double a[3] = {t[0], t[1], t[2]};
    c->n += w;
    c->D[0] += w * a[0] * a[0]; c->D[1] += w * a[1] * a[1]; c->D[2] += w * a[2] * a[2];
    c->D[3] += w * a[0] * a[1]; c->D[4] += w * a[1] * a[2]; c->D[5] += w * a[0] * a[2];
    c->sx += w * x; c->sy += w * y; c->sxx += w * x * x; c->syy += w * y * y;
    c->sxy += w * x * y;
}

/* weights of the constraints for T into p->con_w; D_w, M_w (sums). keep:
 * only the constraints with keep[j] != 0 (NULL: all) get a weight. */
static void reweight(fm_plan *p, fm_robust loss, const double T[3], const uint8_t *keep,
                     con_sums *cw)
{
    const size_t nc = (size_t)p->ncx * p->ncy;
    size_t m = 0;
    for (size_t j = 0; j < nc; ++j) {
        const float *t = p->tau_host + 4 * j;
        p->con_r[j] = NAN;
        if (!(t[3] > 0) || (keep && !keep[j]))
            continue;
        const double r = con_residual_r(p, j, T);
        p->con_r[j] = (float)r;
        p->con_sel[m++] = (float)fabs(r);
    }
    double scale = m ? 1.4826 * fm__select_kth(p->con_sel, m, m / 2) : 0;
    if (!(scale > 0))
        scale = 1e-30; /* an exact fit: any non-zero residual is an outlier */
    const double cs = loss_c(loss) * scale;
    memset(cw, 0, sizeof *cw);
    for (size_t j = 0; j < nc; ++j) {
        const double r = p->con_r[j];
        const double w = r == r && (!keep || keep[j]) ? loss_weight(loss, fabs(r) / cs) : 0;
        p->con_w[j] = (float)w;
        if (!(w > 0))
            continue;
        con_sums_add(p, j, w, cw);
    }
}

/* D = sum w_j tau_j tau_j^T of the vectors in p->tau_host */
static void weighted_D(const fm_plan *p, const float *wc, double D[9])
{
    double packed[6] = {0};
    for (size_t j = 0; j < (size_t)p->ncx * p->ncy; ++j) {
        const float *t = p->tau_host + 4 * j;
        const double w = wc[j];
        if (!(t[3] > 0) || !(w > 0))
            continue;
        packed[0] += w * t[0] * t[0]; packed[1] += w * t[1] * t[1]; packed[2] += w * t[2] * t[2];
        packed[3] += w * t[0] * t[1]; packed[4] += w * t[1] * t[2]; packed[5] += w * t[0] * t[2];
    }
    fm__sym3_unpack(packed, D);
}

/* the median |r_j| of the valid constraints for direction T (selection in
 * p->con_sel); HUGE_VAL when none */
static double median_residual(fm_plan *p, const double T[3])
{
    size_t m = 0;
    for (size_t j = 0; j < (size_t)p->ncx * p->ncy; ++j) {
        const float *t = p->tau_host + 4 * j;
        if (!(t[3] > 0))
            continue;
        p->con_sel[m++] = (float)fabs(con_residual_r(p, j, T));
    }
    return m ? fm__select_kth(p->con_sel, m, m / 2) : HUGE_VAL;
}

static uint64_t rng_next(uint64_t *s)
{
    *s ^= *s >> 12;
    *s ^= *s << 25;
    *s ^= *s >> 27;
    return *s * 2685821657736338717ull;
}

/* Least median of squares over the constraints: T = tau_a x tau_b (the
 * direction perpendicular to two constraints, as T . tau = 0 for rigid
 * flow) for 200 random pairs, and the start T0; the one whose median |r_j|
 * is smallest wins. So the reweighting starts inside the inliers' basin
 * even when the pixel-level fit was pulled away (Huber on a quarter of the
 * image moving on its own). Seeded by the plan's seed: reproducible. */
static void lmeds_constraints(fm_plan *p, const double T0[3], double T[3])
{
    memcpy(T, T0, 3 * sizeof(double));
    double best = median_residual(p, T0);
    const size_t nc = (size_t)p->ncx * p->ncy;
    uint64_t rng = p->options.seed * 0x9E3779B97F4A7C15ull + 0xD1B54A32D192ED03ull;
    for (int h = 0, tries = 0; h < 200 && tries < 4000; ++tries) {
        const size_t a = rng_next(&rng) % nc, b = rng_next(&rng) % nc;
        const float *ta = p->tau_host + 4 * a, *tb = p->tau_host + 4 * b;
        if (a == b || !(ta[3] > 0) || !(tb[3] > 0))
            continue;
        ++h;
        double c[3] = {(double)ta[1] * tb[2] - (double)ta[2] * tb[1],
                       (double)ta[2] * tb[0] - (double)ta[0] * tb[2],
                       (double)ta[0] * tb[1] - (double)ta[1] * tb[0]};
        const double n = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        if (!(n > 0) || !isfinite(n))
            continue;
        for (int i = 0; i < 3; ++i)
            c[i] /= n;
        const double med = median_residual(p, c);
        if (med < best) {
            best = med;
            memcpy(T, c, sizeof c);
        }
    }
}

/* The pixels for the pixel-level parts (Omega by eq. 14, the optimized
 * search, the covariance): each pixel takes the verdict of its nearest
 * constraint centre (kept: w_j > 0); a pixel whose nearest patch gave no
 * constraint (an invalid pixel in it) keeps the pixel-level verdict of the
 * robust general fit in inl. inl is updated in place; weights (if not NULL)
 * gets 1 / 0. */
static void cell_inliers(const fm_plan *p, const float *flow, const uint8_t *mask,
                         uint8_t *inl, float *weights)
{
    for (int32_t row = 0; row < p->height; ++row) {
        long cy = lround((double)(row - p->y0) / p->spacing);
        cy = cy < 0 ? 0 : cy >= p->ncy ? p->ncy - 1 : cy;
        for (int32_t col = 0; col < p->width; ++col) {
            long cx = lround((double)(col - p->x0) / p->spacing);
            cx = cx < 0 ? 0 : cx >= p->ncx ? p->ncx - 1 : cx;
            const size_t j = (size_t)cy * p->ncx + cx, i = (size_t)row * p->width + col;
            const uint8_t v = p->tau_host[4 * j + 3] > 0 ? p->con_w[j] > 0 : inl[i];
            /* the pixel's own validity (kernels/common.cl's fm_flow_valid): a
             * pixel between the patches may be invalid although its nearest
             * patch is not (fuzz_api: weight 1 at an invalid pixel) */
            const float u = flow[2 * i], vv = flow[2 * i + 1];
            const int valid = fabsf(u) <= 1e9f && fabsf(vv) <= 1e9f; /* false for NaN */
            inl[i] = v && valid && (!mask || mask[i]);
            if (weights)
                weights[i] = inl[i];
        }
    }
}

/* The cells are coarse: a cell at the edge of a region that moves on its
 * own carries a row or column of its pixels (3.5% of the mover, which moved
 * Omega by 4e-3 rad/frame). So the pixels of the kept cells are screened by
 * their own residual for T and Omega (eq. 14 on the current pixels): kept
 * where |e| <= 2.53 x 1.4826 median |e| (Tukey weight >= 0.5, the pixel
 * verdict of robust.c), twice. Uses robust.c's host buffers (res_host,
 * sample), which the robust path has allocated. Leaves the field bound with
 * the final pixels and their moments in *m. */
static fm_status refine_pixels(fm_plan *p, const float *flow, const uint8_t *mask,
                               uint8_t *inl, float *weights, const double T[3], fm_moments *m)
{
    const size_t npix = (size_t)p->width * p->height;
    fm_status s = FM_OK;
    for (int round = 0; round < 2 && s == FM_OK; ++round) {
        double E, n, w[3];
        fm_jac_sums js;
        if ((s = fm__given_t(p, T, 1, &E, w, &n, NULL)) != FM_OK ||
            (s = fm__plan_bind(p, flow, mask)) != FM_OK ||
            (s = fm__jacobian_sums(p, FM_OBJ_ML2, T, w, NULL, &js, NULL)) != FM_OK)
            break;
        cl_int err = clEnqueueReadBuffer(p->queue, p->cov_res, CL_TRUE, 0, npix * sizeof(float),
                                         p->res_host, 0, NULL, NULL);
        if (err != CL_SUCCESS) {
            s = fm__fail_cl(err, "reading the residual image");
            break;
        }
        size_t k = 0;
        for (size_t i = 0; i < npix; ++i)
            if (inl[i] && p->res_host[i] == p->res_host[i])
                p->sample[k++] = fabsf(p->res_host[i]);
        if (k < 6)
            break;
        const float lim = (float)(2.53 * 1.4826 * fm__select_kth(p->sample, k, k / 2));
        /* the cells' pixels within the limit (pixels next to the focus of
         * expansion, NaN residual, keep the cell's verdict) */
        for (size_t i = 0; i < npix; ++i) {
            const float r = p->res_host[i];
            if (inl[i] && r == r && !(fabsf(r) <= lim))
                inl[i] = 0;
            if (weights)
                weights[i] = inl[i];
        }
        if ((s = fm__plan_bind(p, flow, inl)) == FM_OK)
            s = fm__pass_moments(p, &p->field, 1, m);
    }
    return s;
}

fm_status fm__subspace_robust(fm_plan *p, fm_method method, const float *flow,
                              const uint8_t *mask, uint8_t *inliers, float *weights,
                              fm_robust loss, const double T0[3], fm_motion *out)
{
    fm_moments m;
    con_sums cs;
    fm_status s = fm__plan_bind(p, flow, mask);
    if (s == FM_OK)
        s = fm__pass_moments(p, &p->field, 1, &m);
    if (s == FM_OK)
        s = run_constraints(p, 0.0, 0, 1, &cs);
    double D[9], M1[9], Mi[9], wvals[3], wvecs[9], vals[3], vecs[9];
    if (s == FM_OK) {
        fm__sym3_unpack(cs.D, D);
        s = check_constraints(p, &cs, &m, D);
    }
    const int sigma_known = p->options.sigma_n > 0;
    double sigma2 = sigma_known ? p->options.sigma_n * p->options.sigma_n : -1;
    if (s == FM_OK) {
        noise_matrix(p, &cs, M1);
        s = whiten(D, M1, Mi, wvals, wvecs);
    }
    if (s != FM_OK) {
        fm__plan_unbind(p);
        return s;
    }
    /* IRLS on the constraints from the better of two starts; subspace-
     * optimized and -dithered iterate with the whitened estimator (the
     * search, or the dithering, follows once, with the final weights) */
    const fm_method inner = method == FM_METHOD_SUBSPACE_OPTIMIZED ||
                                    method == FM_METHOD_SUBSPACE_DITHERED
                                ? FM_METHOD_SUBSPACE_WHITENED
                                : method;
    double T[3], Mw[9] = {0}, Dw[9] = {0};
    lmeds_constraints(p, T0, T);
    const fm_robust passes[2] = {FM_ROBUST_TUKEY, loss};
    const int npass = loss == FM_ROBUST_TUKEY ? 1 : 2;
    int iters = 0;
    con_sums cw;
    for (int pass = 0; pass < npass && s == FM_OK; ++pass) {
        if (pass == 1) /* what the Tukey pass rejected stays rejected */
            for (size_t j = 0; j < (size_t)p->ncx * p->ncy; ++j)
                p->con_keep[j] = p->con_w[j] > 0;
        for (int it = 0; it < 50; ++it) {
            reweight(p, passes[pass], T, pass ? p->con_keep : NULL, &cw);
            ++iters;
            if (cw.n < 3) {
                s = fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS,
                             "robust subspace estimation: fewer than 3 constraint vectors "
                             "keep a weight (%.3g in all)", cw.n);
                break;
            }
            fm__sym3_unpack(cw.D, Dw);
            noise_matrix(p, &cw, Mw);
            double s2 = sigma2;
            if (!sigma_known) {
                if ((s = whiten(Dw, Mw, Mi, wvals, wvecs)) != FM_OK)
                    break;
                s2 = fmax(wvals[0], 0.0);
            }
            double Tn[3];
            if ((s = estimator(inner, Dw, Mw, s2, Tn, vals, vecs)) != FM_OK)
                break;
            double dot = Tn[0] * T[0] + Tn[1] * T[1] + Tn[2] * T[2];
            if (dot < 0) {
                for (int i = 0; i < 3; ++i)
                    Tn[i] = -Tn[i];
                dot = -dot;
            }
            memcpy(T, Tn, sizeof T);
            if (1 - dot < 1e-14)
                break;
        }
    }
    /* the final estimate: the method's own, unweighted, on the constraints
     * the reweighting kept (weight > 0), so that the constraint-level
     * covariance (unit weights, [EB] section 3) describes it */
    if (s == FM_OK) {
        const size_t nc = (size_t)p->ncx * p->ncy;
        for (size_t j = 0; j < nc; ++j)
            p->con_keep[j] = p->con_w[j] > 0;
        memset(&cw, 0, sizeof cw);
        for (size_t j = 0; j < nc; ++j) {
            p->con_w[j] = p->con_keep[j] ? 1.f : 0.f;
            if (!p->con_keep[j])
                continue;
            con_sums_add(p, j, 1.0, &cw);
        }
        fm__sym3_unpack(cw.D, Dw);
        noise_matrix(p, &cw, Mw);
    }
    /* the final matrices: those of the last weights */
    if (s == FM_OK && !sigma_known) {
        s = whiten(Dw, Mw, Mi, wvals, wvecs);
        sigma2 = fmax(wvals[0], 0.0);
    }
    if (s == FM_OK && method == FM_METHOD_SUBSPACE_DITHERED) {
        /* dither with the noise of the inliers (the full field's estimate
         * carries the outliers), then D of the dithered vectors with the
         * final weights */
        const double sd = sqrt(sigma2) / sqrt(p->camera.fx * p->camera.fy);
        uint64_t h = p->options.seed ^ 0x9E3779B97F4A7C15ull;
        for (int i = 0; i < 6; ++i) {
            uint64_t bits;
            memcpy(&bits, &cs.D[i], sizeof bits);
            h = (h ^ bits) * 0x100000001B3ull;
            h ^= h >> 29;
        }
        con_sums cd;
        if ((s = run_constraints(p, sd, h, 1, &cd)) == FM_OK)
            weighted_D(p, p->con_w, Dw);
    }
    if (s == FM_OK)
        s = estimator(method, Dw, Mw, sigma2, T, vals, vecs);
    if (s != FM_OK) {
        fm__plan_unbind(p);
        return s;
    }
    size_t used = 0;
    for (size_t j = 0; j < (size_t)p->ncx * p->ncy; ++j)
        used += p->con_w[j] > 0;
    out->n_constraints = (int64_t)used;
    out->sigma_n = sqrt(sigma2);
    memcpy(out->eigenvalues, vals, sizeof vals);
    memcpy(out->eigenvectors, vecs, sizeof vecs);
    out->condition = fm__condition(vals);
    if (vals[1] - vals[0] <= 32 * FLT_EPSILON * fabs(vals[2]))
        out->flags |= FM_FLAG_AMBIGUOUS;
    /* pixel level on the pixels of the kept constraints */
    cell_inliers(p, flow, mask, inliers, weights);
    if ((s = fm__plan_bind(p, flow, inliers)) == FM_OK)
        s = fm__pass_moments(p, &p->field, 1, &m);
    if (s == FM_OK && m.n_valid >= 6)
        s = refine_pixels(p, flow, mask, inliers, weights, T, &m);
    if (s == FM_OK && m.n_valid < 6)
        s = fm__fail(FM_ERR_TOO_FEW_CONSTRAINTS, "robust estimation kept %lld pixel(s)",
                     (long long)m.n_valid);
    out->n_valid = m.n_valid;
    if (s == FM_OK && method == FM_METHOD_SUBSPACE_OPTIMIZED) {
        /* v1, v2 of the reweighted D (T = v1 now) */
        const double v2[3] = {vecs[1], vecs[4], vecs[7]};
        cl_mem fw = NULL;
        s = fm__optimize_phi(p, &m, T, v2, out, &fw);
        if (s == FM_OK && !wants_covariance(p))
            fm__covariance_skipped(out);
        else if (s == FM_OK)
            s = optimized_covariance(p, vals, vecs, p->con_w, fw, out);
        out->iterations += iters;
    } else if (s == FM_OK) {
        memcpy(out->T, T, sizeof T);
        out->flags |= FM_FLAG_HAS_T;
        s = fm__finish_with_rotation(p, &m, NULL, out);
        if (s == FM_OK && !wants_covariance(p))
            fm__covariance_skipped(out);
        else if (s == FM_OK)
            s = subspace_covariance(p, method, Dw, Mw, sigma2, sigma_known, p->con_w, out);
        out->iterations = iters;
    }
    /* on the kept pixels (bound as the mask) */
    if (s == FM_OK)
        s = pixel_check(p, &m, out);
    fm__plan_unbind(p);
    return s;
}
