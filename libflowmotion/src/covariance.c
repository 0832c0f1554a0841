/* covariance.c - how far to trust an estimate: the first-order covariance of
 * the estimator's own equations, as a sandwich.
 *
 * An estimate theta (the tangent-plane coordinates t1, t2 of T and Omega)
 * minimises sum_i w_i e_i(theta)^2 for a per-pixel residual e of the
 * method's objective (kernels/covariance.cl lists them: ML_2 [BH] eq. 17 /
 * [EB] eq. 14, ML_ab [BH] eq. 72-74, translation-only [BH] eq. 37,
 * rotation [BH] eq. 63). Perturbing the normal equations sum w e J = 0 to
 * first order in the flow noise gives delta theta = -H^-1 sum w e J with the
 * Gauss-Newton matrix H = sum w J J^T (its T block less the share the flow
 * noise contributes through J itself, which is all of it when there is no
 * translational signal: kernels/covariance.cl), so
 *   cov = kappa * n / (n - p) * H^-1 S H^-1,  S = sum w^2 e^2 J J^T,
 * S being the heteroscedasticity-consistent estimate (White's HC0, with the
 * HC1 factor n / (n - p)) of the covariance of sum w e J when the pixels'
 * errors are independent, and kappa >= 1 the variance inflation of
 * correlated residuals (estimated flow is smooth): kappa = (1 + 2 sum_k
 * rho_x(k)) (1 + 2 sum_k rho_y(k)), the lag correlations of the residual
 * image summed (trapezoid rule over the lags 1, 2, 3, 4, 6, ..., 64) up to
 * the first lag whose correlation is below 2 / sqrt(pairs) (Sokal's
 * window), for a separable correlation model. For independent pixels
 * kappa ~ 1 + O(1 / sqrt(n)).
 *
 * When H is singular (to 1e-12 after Jacobi scaling), the T block's rms
 * angle would exceed 180 degrees, or the translation is weak on the
 * weighted pixels (as FM_FLAG_WEAK_TRANSLATION: after the rotation the rms
 * flow along A T at most twice the rms across it, here with the weights of
 * the sums: a linearisation around such a T describes the noise, e.g. ML_2
 * then reported 1-20 degrees on pure rotations, from the pixels near the
 * focus of expansion it chose), T is undetermined: the T block is reported as (pi^2 / 2) I (T_sigma_deg =
 * 180) and Omega's block is its covariance given T.
 *
 * Threads: uses the plan's kernels and buffers (one thread per plan). */
#include <float.h>
#include <lapacke.h>
#include <math.h>
#include <string.h>

#include "passes.h"

#define FM_PI 3.14159265358979323846
/* the variance of an undetermined Omega component (never reached by the
 * estimators, which refuse a singular rotation system first) */
#define FM_OMEGA_UNDETERMINED 1e300

static const int lag_values[FM_NLAGS] = {1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64};

void fm__tangent_basis(const double T[3], double e1[3], double e2[3])
{
    int ax = 0;
    for (int i = 1; i < 3; ++i)
        if (fabs(T[i]) < fabs(T[ax]))
            ax = i;
    const double a[3] = {ax == 0, ax == 1, ax == 2};
    e1[0] = T[1] * a[2] - T[2] * a[1];
    e1[1] = T[2] * a[0] - T[0] * a[2];
    e1[2] = T[0] * a[1] - T[1] * a[0];
    const double n = sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]);
    for (int i = 0; i < 3; ++i)
        e1[i] /= n;
    e2[0] = T[1] * e1[2] - T[2] * e1[1];
    e2[1] = T[2] * e1[0] - T[0] * e1[2];
    e2[2] = T[0] * e1[1] - T[1] * e1[0];
}

/* 1 + 2 sum_{k >= 1} rho(k) along one direction (0 = x, 1 = y) */
static double axis_factor(const double *s, int dir)
{
    double area = 0, pk = 0, pr = 1; /* trapezoid from lag 0, where rho = 1 */
    for (int L = 0; L < FM_NLAGS; ++L) {
        const double *q = s + (L * 2 + dir) * 4;
        const double n = q[0], ab = q[1], aa = q[2], bb = q[3];
        if (!(n >= 10 && aa > 0 && bb > 0))
            break;
        const double r = ab / sqrt(aa * bb);
        if (!(r >= 2 / sqrt(n)))
            break;
        area += 0.5 * (pr + r) * (lag_values[L] - pk);
        pk = lag_values[L];
        pr = r;
    }
    /* sum_{k=1}^{K} rho(k) ~ area from 0 to K - rho(0)/2 + rho(K)/2 */
    const double sum = pk > 0 ? area - 0.5 + 0.5 * pr : 0.0;
    return fmax(1.0, 1.0 + 2.0 * sum);
}

double fm__kappa_from_lags(const double sums[FM_NLAGROW])
{
    const double k = axis_factor(sums, 0) * axis_factor(sums, 1);
    return isfinite(k) ? k : 1.0;
}

/* The pairs (a, b) of one lag along a row segment: a = g[i], b = g[i + d],
 * i < n, both not NaN. The sums run in the order of i, as the loop over the
 * whole grid did (so the result does not depend on the loop's form). */
static void lag_pairs(const float *a, const float *b, int n, double q[4])
{
    double c = q[0], ab = q[1], aa = q[2], bb = q[3];
    for (int i = 0; i < n; ++i) {
        const double x = a[i], y = b[i];
        if (x == x && y == y) {
            c += 1; ab += x * y; aa += x * x; bb += y * y;
        }
    }
    q[0] = c; q[1] = ab; q[2] = aa; q[3] = bb;
}

void fm__lag_sums_host(const float *g, int w, int h, double sums[FM_NLAGROW])
{
    memset(sums, 0, FM_NLAGROW * sizeof(double));
    /* large grids (the dense S = 1 constraints: one per pixel) from every
     * n-th row, keeping at least FM_COV_PIXELS constraints, as the pixel
     * residuals' fm_lagcorr pass (plan.c); every row of smaller ones */
    const int64_t np = (int64_t)w * h, cap = h / 8 > 1 ? h / 8 : 1;
    const int step = np / FM_COV_PIXELS < 1 ? 1 : np / FM_COV_PIXELS > cap
                         ? (int)cap : (int)(np / FM_COV_PIXELS);
    for (int L = 0; L < FM_NLAGS; ++L) {
        const int k = lag_values[L];
        double *qx = sums + (L * 2) * 4, *qy = sums + (L * 2 + 1) * 4;
        for (int r = 0; r < h; r += step) {
            const float *row = g + (size_t)r * w;
            if (k < w)
                lag_pairs(row, row + k, w - k, qx);
            if (r + k < h)
                lag_pairs(row, row + (size_t)k * w, w, qy);
        }
    }
}

static void unpack5(const double *packed, double m[25])
{
    int k = 0;
    for (int a = 0; a < 5; ++a)
        for (int b = a; b < 5; ++b, ++k)
            m[a * 5 + b] = m[b * 5 + a] = packed[k];
}

/* The Jacobian pass over every sum_step-th row; amin2 < 0: the
 * covariance's exclusion of the pixels near the focus of expansion (see
 * kernels/covariance.cl), else that bound. */
static fm_status jacobian_sums_at(fm_plan *p, fm_objective obj, const double T[3],
                                  const double omega[3], cl_mem weights, int sum_step,
                                  double amin2_in, int gn, fm_jac_sums *js);

fm_status fm__jacobian_sums(fm_plan *p, fm_objective obj, const double T[3],
                            const double omega[3], cl_mem weights, fm_jac_sums *js,
                            double *kappa)
{
    fm_status s = jacobian_sums_at(p, obj, T, omega, weights, p->cov_row_step, -1, 0, js);
    if (s != FM_OK || !kappa)
        return s;
    /* the residual correlations of the image just written */
    double lags[FM_NLAGROW];
    if ((s = fm__pass_lagcorr(p, p->cov_res, p->lag_row_step, lags)) != FM_OK)
        return s;
    *kappa = fm__kappa_from_lags(lags);
    return FM_OK;
}

static fm_status jacobian_sums_at(fm_plan *p, fm_objective obj, const double T[3],
                                  const double omega[3], cl_mem weights, int sum_step,
                                  double amin2_in, int gn, fm_jac_sums *js)
{
    double e1[3] = {0, 0, 0}, e2[3] = {0, 0, 0};
    const int rot = obj == FM_OBJ_ROTATION;
    if (!rot)
        fm__tangent_basis(T, e1, e2);
    const int trans = obj == FM_OBJ_ML2_TRANSLATION || obj == FM_OBJ_MLAB_TRANSLATION;
    const int kobj = obj == FM_OBJ_ML2_OMEGA ? FM_OBJ_ML2 : (int)obj;
    const double t3[3] = {rot ? 0 : T[0], rot ? 0 : T[1], rot ? 0 : T[2]};
    const double w3[3] = {trans ? 0 : omega[0], trans ? 0 : omega[1], trans ? 0 : omega[2]};
    const double px2 = p->camera.fx * p->camera.fy;
    /* pixels within 2 px of the focus of expansion carry no T information
     * (kernels/covariance.cl) */
    const double amin2 = rot ? 0 : amin2_in >= 0 ? amin2_in
                                 : fmax(4 * T[2] * T[2] / px2, 1e-12);
    double sum[FM_NCOV];
    size_t srows;
    fm_status s = fm__pass_jacobian(p, &p->field, t3, w3, e1, e2, kobj, weights, sum_step, amin2,
                                    gn, p->cov_res, sum, &srows);
    if (s != FM_OK)
        return s;
    const size_t rows = (size_t)p->height;
    /* sampled rows stand for their blocks of sum_step rows: scale by the
     * sampling fraction (exact, 1, when every row is used) */
    const double scale = (double)rows / (double)srows;
    if (sum_step > 1)
        for (int j = 0; j < FM_NCOV; ++j)
            sum[j] *= scale;
    js->n = sum[0];
    js->sw = sum[1];
    js->se2 = sum[2];
    js->sepx = sum[3];
    unpack5(sum + 4, js->H);
    unpack5(sum + 19, js->S);
    /* the translation evidence of the weighted pixels, as
     * fm__check_translation's: the rms flow along A T (after Omega) at most
     * twice the rms flow across it */
    js->along = sum[37];
    js->weak = obj != FM_OBJ_ROTATION && !(sum[37] > 4 * sum[3] / px2);
    /* the signal's information: H_TT less the noise's share (covariance.cl) */
    js->H[0] -= sum[34];
    js->H[1] -= sum[35];
    js->H[5] -= sum[35];
    js->H[6] -= sum[36];
    memcpy(js->N, sum + 34, sizeof js->N);
    memcpy(js->g, sum + 38, sizeof js->g);
    return FM_OK;
}

/* Over the parameters idx[0..np-1]: Hi = H^-1 (Jacobi-scaled, by the
 * eigen-decomposition) and C = scale * Hi S Hi, written to the idx rows and
 * columns of 5 x 5 arrays. Returns 0 (and writes nothing) when H is singular
 * there: a non-positive diagonal, or an eigenvalue of the scaled matrix
 * (unit diagonal) below 1e-12 of the largest. */
static int sandwich(const fm_jac_sums *js, const int *idx, int np, double scale, double C[25],
                    double Hi_out[25])
{
    double d[5], A[25], vals[5], Hi[25] = {0};
    for (int i = 0; i < np; ++i) {
        const double h = js->H[idx[i] * 6];
        if (!(h > 0) || !isfinite(h))
            return 0;
        d[i] = 1 / sqrt(h);
    }
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j)
            A[i * np + j] = js->H[idx[i] * 5 + idx[j]] * d[i] * d[j];
    if (fm__dsyev_rows(np, A, vals) != 0) /* LAPACKE_dsyev, row-major, no allocation */
        return 0;
    if (!(vals[0] > 1e-12 * vals[np - 1]))
        return 0;
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j) {
            double s = 0;
            for (int k = 0; k < np; ++k)
                s += A[i * np + k] * A[j * np + k] / vals[k];
            Hi[i * np + j] = s * d[i] * d[j];
        }
    double HS[25];
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j) {
            double s = 0;
            for (int k = 0; k < np; ++k)
                s += Hi[i * np + k] * js->S[idx[k] * 5 + idx[j]];
            HS[i * np + j] = s;
        }
    for (int i = 0; i < np; ++i)
        for (int j = 0; j < np; ++j) {
            double s = 0;
            for (int k = 0; k < np; ++k)
                s += HS[i * np + k] * Hi[k * np + j];
            C[idx[i] * 5 + idx[j]] = scale * s;
            if (Hi_out)
                Hi_out[idx[i] * 5 + idx[j]] = Hi[i * np + j];
        }
    for (int i = 0; i < np; ++i) /* exactly symmetric */
        for (int j = 0; j < i; ++j)
            C[idx[i] * 5 + idx[j]] = C[idx[j] * 5 + idx[i]] =
                0.5 * (C[idx[i] * 5 + idx[j]] + C[idx[j] * 5 + idx[i]]);
    for (int i = 0; i < np; ++i)
        if (!isfinite(C[idx[i] * 6]) || C[idx[i] * 6] < 0)
            return 0;
    return 1;
}

static const int IDX_ALL[5] = {0, 1, 2, 3, 4}, IDX_OMEGA[3] = {2, 3, 4};

/* the T block undetermined: (pi^2/2) I, no correlation with Omega */
static void cap_t_block(double C[25])
{
    for (int i = 0; i < 5; ++i)
        for (int j = 0; j < 5; ++j)
            if (i < 2 || j < 2)
                C[i * 5 + j] = 0;
    C[0] = C[6] = 0.5 * FM_PI * FM_PI;
}

static void finish(fm_motion *out, const double C[25], int has_t, double sepx, double den,
                   double kappa)
{
    for (int i = 0; i < 5; ++i) /* exactly symmetric */
        for (int j = 0; j < 5; ++j)
            out->cov[i * 5 + j] = i <= j ? C[i * 5 + j] : C[j * 5 + i];
    out->T_sigma_deg = has_t ? sqrt(fmax(C[0] + C[6], 0.0)) * 180 / FM_PI : 0;
    out->sigma_px = den > 0 && sepx > 0 ? sqrt(sepx / den) : 0;
    out->kappa = kappa;
}

static fm_status covariance_core(fm_plan *p, fm_objective obj, cl_mem weights, fm_motion *out,
                                 fm_jac_sums *js_out);

fm_status fm__covariance(fm_plan *p, fm_objective obj, cl_mem weights, fm_motion *out)
{
    return covariance_core(p, obj, weights, out, NULL);
}

/* The noise bias of the ML_ab norm ([BH] section 5, eq. 72-74: e = (A T) x
 * (u - B Omega)): with flow noise of variance s2 per component (normalised
 * units), E[sum w e^2] = E_clean + s2 T^T Q T, Q = sum w A^T A = [[Sw, 0,
 * -Swx], [0, Sw, -Swy], [-Swx, -Swy, Sw(x^2 + y^2)]], whose gradient 2 s2
 * E^T Q T moves the minimum by b = -Hs^-1 s2 E^T Q T in T's tangent plane,
 * Hs = H_TT - H_TO H_OO^-1 H_OT (general) or H_TT (translation) of the
 * signal's H (js: the noise's share removed). auto.c derives it and chooses
 * by it (mlab_choice); bh-general reports it (fm__covariance_mlab). geom:
 * Sw, Swx, Swy, Sw(x^2 + y^2) of the weighted moments. Returns 0 where Hs or
 * H_OO is singular. */
int fm__mlab_bias(const fm_jac_sums *js, int general, const double geom[4], const double T[3],
                  const double e1[3], const double e2[3], double s2, fm_mlab_bias *mb)
{
    const double *E[2] = {e1, e2};
    const double g0 = geom[0], gx = geom[1], gy = geom[2], gr = geom[3];
    const double Q[9] = {g0, 0, -gx, 0, g0, -gy, -gx, -gy, gr};
    for (int i = 0; i < 3; ++i) {
        mb->QT[i] = Q[i * 3] * T[0] + Q[i * 3 + 1] * T[1] + Q[i * 3 + 2] * T[2];
        for (int k = 0; k < 2; ++k)
            mb->QE[k][i] = Q[i * 3] * E[k][0] + Q[i * 3 + 1] * E[k][1] + Q[i * 3 + 2] * E[k][2];
    }
    mb->TQT = T[0] * mb->QT[0] + T[1] * mb->QT[1] + T[2] * mb->QT[2];
    double *Hs = mb->Hs;
    Hs[0] = js->H[0]; Hs[1] = js->H[1]; Hs[2] = js->H[5]; Hs[3] = js->H[6];
    if (general) {
        double Hoo[9], x[3];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                Hoo[i * 3 + j] = js->H[(2 + i) * 5 + 2 + j];
        for (int t = 0; t < 2; ++t) {
            const double hot[3] = {js->H[2 * 5 + t], js->H[3 * 5 + t], js->H[4 * 5 + t]};
            if (fm__solve3(Hoo, hot, x) != FM_OK)
                return 0;
            for (int u = 0; u < 2; ++u)
                Hs[u * 2 + t] -= js->H[u * 5 + 2] * x[0] + js->H[u * 5 + 3] * x[1] +
                                 js->H[u * 5 + 4] * x[2];
        }
    }
    mb->det = Hs[0] * Hs[3] - Hs[1] * Hs[2];
    if (!(Hs[0] > 0 && Hs[3] > 0 && mb->det > 1e-12 * Hs[0] * Hs[3]))
        return 0;
    double g[2];
    for (int k = 0; k < 2; ++k)
        g[k] = s2 * (E[k][0] * mb->QT[0] + E[k][1] * mb->QT[1] + E[k][2] * mb->QT[2]);
    mb->b[0] = -(Hs[3] * g[0] - Hs[1] * g[1]) / mb->det;
    mb->b[1] = -(-Hs[2] * g[0] + Hs[0] * g[1]) / mb->det;
    return 1;
}

fm_status fm__covariance_mlab(fm_plan *p, const fm_moments *m, cl_mem weights, fm_motion *out)
{
    if (!p->options.covariance) {
        fm__covariance_skipped(out);
        return FM_OK;
    }
    fm_jac_sums js;
    js.n = 0;
    fm_status s = covariance_core(p, FM_OBJ_MLAB, weights, out, &js);
    if (s != FM_OK || !(out->flags & FM_FLAG_HAS_T) || !(js.n > 6) ||
        !(out->T_sigma_deg < 90) || !(out->sigma_px > 0))
        return s;
    /* the bias at the estimate, for the noise its residuals show, added to
     * the T block: the cone then covers the mean squared error, not the
     * spread alone (64 px, FOV 30, T 30 deg off the axis, 5% noise:
     * bh-general 12 deg off at T_sigma 1.2-1.5, every trial outside its
     * cone) */
    const double geom[4] = {m->geom[0], m->geom[fm__mono(1, 0)], m->geom[fm__mono(0, 1)],
                            m->geom[fm__mono(2, 0)] + m->geom[fm__mono(0, 2)]};
    const double s2 = out->sigma_px * out->sigma_px / (p->camera.fx * p->camera.fy);
    fm_mlab_bias mb;
    if (!fm__mlab_bias(&js, 1, geom, out->T, out->tangent, out->tangent + 3, s2, &mb))
        return FM_OK;
    const double *b = mb.b;
    out->cov[0] += b[0] * b[0];
    out->cov[1] += b[0] * b[1];
    out->cov[5] += b[1] * b[0];
    out->cov[6] += b[1] * b[1];
    out->T_sigma_deg = sqrt(fmax(out->cov[0] + out->cov[6], 0.0)) * 180 / FM_PI;
    return FM_OK;
}

static fm_status covariance_core(fm_plan *p, fm_objective obj, cl_mem weights, fm_motion *out,
                                 fm_jac_sums *js_out)
{
    memset(out->cov, 0, sizeof out->cov);
    memset(out->tangent, 0, sizeof out->tangent);
    out->T_sigma_deg = out->sigma_px = 0;
    out->kappa = 1;
    const int rot = obj == FM_OBJ_ROTATION, given_t = obj == FM_OBJ_ML2_OMEGA;
    const int trans = obj == FM_OBJ_ML2_TRANSLATION || obj == FM_OBJ_MLAB_TRANSLATION;
    const int has_t = !rot && !given_t, has_omega = !trans;
    fm_jac_sums js;
    double kappa = 1;
    fm_status s = fm__jacobian_sums(p, obj, out->T, out->omega, weights, &js, &kappa);
    if (s != FM_OK)
        return s;
    if (!rot) {
        double e1[3], e2[3];
        fm__tangent_basis(out->T, e1, e2);
        memcpy(out->tangent, e1, sizeof e1);
        memcpy(out->tangent + 3, e2, sizeof e2);
    }
    const int *idx = has_t ? (has_omega ? IDX_ALL : IDX_ALL) : IDX_OMEGA;
    const int np = has_t ? (has_omega ? 5 : 2) : 3;
    /* observations: one per pixel, two for the 2-D rotation residual */
    const double nobs = rot ? 2 * js.n : js.n, wobs = rot ? 2 * js.sw : js.sw;
    double C[25] = {0};
    int ok = nobs > np && sandwich(&js, idx, np, kappa * nobs / (nobs - np), C, NULL);
    if (has_t && (!ok || !(C[0] + C[6] <= FM_PI * FM_PI) ||
                  js.weak)) {
        /* T undetermined; Omega (if estimated) given T */
        memset(C, 0, sizeof C);
        cap_t_block(C);
        if (has_omega && !(nobs > 3 &&
                           sandwich(&js, IDX_OMEGA, 3, kappa * nobs / (nobs - 3), C, NULL)))
            C[12] = C[18] = C[24] = FM_OMEGA_UNDETERMINED;
    } else if (!has_t && !ok) {
        C[12] = C[18] = C[24] = FM_OMEGA_UNDETERMINED;
    }
    finish(out, C, has_t, js.sepx, wobs - np, kappa);
    if (js_out)
        *js_out = js;
    return FM_OK;
}

/* The covariance of the difference of two M-estimates of one objective on
 * one field, a with weights w_a and b with w_b (auto.c's choice of its final
 * inlier set). To first order each is linear in the flow noise, delta_a =
 * -B_a^-1 sum w_a e J with the bread B_a = h_a H_a (h_a = sum psi' / sum w,
 * the M-estimator's factor; 1 for a hard inlier set), so
 *   V = B_a^-1 S_a B_a^-1 + B_b^-1 S_b B_b^-1 - B_a^-1 S_x B_b^-1
 *       - B_b^-1 S_x B_a^-1,   S_x = sum w_a w_b e^2 J J^T,
 * the sums taken at one (T, Omega) (ja, jb, and jx from the weights
 * sqrt(w_a w_b)) and scaled as the covariance, kappa n / (n - p). Writes
 * V's T block (2 x 2, row-major, T's tangent basis); returns 0 where a bread
 * is singular. */
int fm__covariance_difference(const fm_jac_sums *ja, double ha, const fm_jac_sums *jb,
                              double hb, const fm_jac_sums *jx, double kappa, int translation,
                              double V[4])
{
    const int np = translation ? 2 : 5;
    double C[25], Ha[25] = {0}, Hb[25] = {0};
    if (!(ja->n > np && ha > 0 && hb > 0) || !sandwich(ja, IDX_ALL, np, 1.0, C, Ha) ||
        !sandwich(jb, IDX_ALL, np, 1.0, C, Hb))
        return 0;
    for (int i = 0; i < 25; ++i) {
        Ha[i] /= ha;
        Hb[i] /= hb;
    }
    const double f = kappa * ja->n / (ja->n - np);
    for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 2; ++j) {
            double v = 0;
            for (int k = 0; k < np; ++k)
                for (int l = 0; l < np; ++l)
                    v += Ha[i * 5 + k] * ja->S[k * 5 + l] * Ha[l * 5 + j] +
                         Hb[i * 5 + k] * jb->S[k * 5 + l] * Hb[l * 5 + j] -
                         Ha[i * 5 + k] * jx->S[k * 5 + l] * Hb[l * 5 + j] -
                         Hb[i * 5 + k] * jx->S[k * 5 + l] * Ha[l * 5 + j];
            V[i * 2 + j] = f * v;
        }
    V[1] = V[2] = 0.5 * (V[1] + V[2]);
    return isfinite(V[0]) && isfinite(V[1]) && isfinite(V[3]);
}

void fm__covariance_skipped(fm_motion *out)
{
    for (int i = 0; i < 25; ++i)
        out->cov[i] = NAN;
    memset(out->tangent, 0, sizeof out->tangent);
    out->T_sigma_deg = out->sigma_px = out->kappa = NAN;
}

fm_status fm__report_covariance(fm_plan *p, fm_objective obj, cl_mem weights, fm_motion *out)
{
    if (!p->options.covariance) {
        fm__covariance_skipped(out);
        return FM_OK;
    }
    return fm__covariance(p, obj, weights, out);
}

fm_status fm__gauss_newton_step(fm_plan *p, fm_objective obj, int row_step, const double T[3],
                                const double omega[3], cl_mem weights, double step[5],
                                double g_t[2], double hi_tt[4], int *ok)
{
    *ok = 0;
    fm_jac_sums js;
    /* row_step >= 1: those rows and every pixel but those at the focus of
     * expansion itself (1e-12: |A T| 1e-6 in normalised units), the
     * objective as given_t.c evaluates it on the same rows */
    fm_status s = row_step >= 1
                      ? jacobian_sums_at(p, obj, T, omega, weights, row_step, 1e-12, 1, &js)
                      : jacobian_sums_at(p, obj, T, omega, weights, p->cov_row_step, -1, 1, &js);
    if (s != FM_OK)
        return s;
    const int trans = obj == FM_OBJ_ML2_TRANSLATION || obj == FM_OBJ_MLAB_TRANSLATION;
    const int np = trans ? 2 : 5;
    if (!(js.n > np))
        return FM_OK;
    /* the step minimises sum w (e + J d)^2: the whole H, the noise's share
     * included */
    double C[25] = {0}, Hi[25] = {0};
    js.H[0] += js.N[0];
    js.H[1] += js.N[1];
    js.H[5] += js.N[1];
    js.H[6] += js.N[2];
    if (!sandwich(&js, IDX_ALL, np, 1.0, C, Hi))
        return FM_OK;
    for (int i = 0; i < 5; ++i) {
        double v = 0;
        for (int j = 0; j < np; ++j)
            v += Hi[i * 5 + j] * js.g[j];
        step[i] = i < np ? -v : 0;
    }
    if (g_t) {
        g_t[0] = js.g[0];
        g_t[1] = js.g[1];
    }
    if (hi_tt) {
        hi_tt[0] = Hi[0];
        hi_tt[1] = hi_tt[2] = 0.5 * (Hi[1] + Hi[5]);
        hi_tt[3] = Hi[6];
    }
    *ok = 1;
    return FM_OK;
}

fm_status fm__covariance_given_t_block(fm_plan *p, cl_mem weights, const double Ctt[4],
                                       double kappa_t, fm_motion *out)
{
    memset(out->cov, 0, sizeof out->cov);
    fm_jac_sums js;
    double kappa = 1, e1[3], e2[3];
    fm_status s = fm__jacobian_sums(p, FM_OBJ_ML2, out->T, out->omega, weights, &js, &kappa);
    if (s != FM_OK)
        return s;
    fm__tangent_basis(out->T, e1, e2);
    memcpy(out->tangent, e1, sizeof e1);
    memcpy(out->tangent + 3, e2, sizeof e2);
    double C[25] = {0}, Hi[25] = {0};
    const double nobs = js.n;
    int t_ok = Ctt != NULL;
    for (int i = 0; t_ok && i < 4; ++i)
        t_ok = isfinite(Ctt[i]);
    t_ok = t_ok && Ctt[0] >= 0 && Ctt[3] >= 0 && Ctt[0] + Ctt[3] <= FM_PI * FM_PI &&
           !js.weak;
    /* Omega given T ([EB] eq. 14), over the pixels' own noise */
    const int ok = nobs > 5 && sandwich(&js, IDX_OMEGA, 3, kappa * nobs / (nobs - 5), C, Hi);
    if (!ok)
        C[12] = C[18] = C[24] = FM_OMEGA_UNDETERMINED;
    if (!t_ok) {
        cap_t_block(C);
    } else {
        C[0] = Ctt[0]; C[1] = Ctt[1]; C[5] = Ctt[2]; C[6] = Ctt[3];
        if (ok) {
            /* G = dOmega/dT = -H_OO^-1 H_OT (3 x 2): Omega follows T */
            double G[3][2];
            for (int i = 0; i < 3; ++i)
                for (int t = 0; t < 2; ++t) {
                    double g = 0;
                    for (int k = 0; k < 3; ++k)
                        g -= Hi[(2 + i) * 5 + 2 + k] * js.H[(2 + k) * 5 + t];
                    G[i][t] = g;
                }
            for (int i = 0; i < 3; ++i) {
                for (int t = 0; t < 2; ++t) { /* Cov(Omega, t) = G Ctt */
                    const double c = G[i][0] * Ctt[t] + G[i][1] * Ctt[2 + t];
                    C[(2 + i) * 5 + t] = C[t * 5 + 2 + i] = c;
                }
                for (int j = 0; j < 3; ++j) { /* + G Ctt G^T */
                    double c = 0;
                    for (int a = 0; a < 2; ++a)
                        for (int b = 0; b < 2; ++b)
                            c += G[i][a] * Ctt[a * 2 + b] * G[j][b];
                    C[(2 + i) * 5 + 2 + j] += c;
                }
            }
        }
    }
    finish(out, C, 1, js.sepx, js.sw - 5, kappa_t);
    return FM_OK;
}

fm_status fm__covariance_in_plane(fm_plan *p, const double v3[3], double var_o, cl_mem wts,
                                  fm_motion *out)
{
    memset(out->cov, 0, sizeof out->cov);
    fm_jac_sums js, jr;
    double kappa = 1, e1[3], e2[3];
    fm_status s = fm__jacobian_sums(p, FM_OBJ_ML2, out->T, out->omega, wts, &js, &kappa);
    if (s != FM_OK)
        return s;
    const double *T = out->T;
    fm__tangent_basis(T, e1, e2);
    memcpy(out->tangent, e1, sizeof e1);
    memcpy(out->tangent + 3, e2, sizeof e2);
    /* the in-plane direction e_phi = v3 x T and the out-of-plane one (v3
     * on T's tangent plane), in tangent coordinates: the columns of R */
    double ep[3] = {v3[1] * T[2] - v3[2] * T[1], v3[2] * T[0] - v3[0] * T[2],
                    v3[0] * T[1] - v3[1] * T[0]};
    const double vt = v3[0] * T[0] + v3[1] * T[1] + v3[2] * T[2];
    double vo[3] = {v3[0] - vt * T[0], v3[1] - vt * T[1], v3[2] - vt * T[2]};
    const double ne = sqrt(ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2]);
    const double no = sqrt(vo[0] * vo[0] + vo[1] * vo[1] + vo[2] * vo[2]);
    double R[25] = {0};
    for (int i = 2; i < 5; ++i)
        R[i * 6] = 1;
    for (int k = 0; k < 3; ++k) {
        R[0] += e1[k] * ep[k] / ne; R[5] += e2[k] * ep[k] / ne;
        R[1] += e1[k] * vo[k] / no; R[6] += e2[k] * vo[k] / no;
    }
    /* H' = R^T H R, S' = R^T S R over (phi, o, Omega) */
    jr = js;
    for (int a = 0; a < 5; ++a)
        for (int b = 0; b < 5; ++b) {
            double h = 0, sv = 0;
            for (int i = 0; i < 5; ++i)
                for (int j = 0; j < 5; ++j) {
                    h += R[i * 5 + a] * js.H[i * 5 + j] * R[j * 5 + b];
                    sv += R[i * 5 + a] * js.S[i * 5 + j] * R[j * 5 + b];
                }
            jr.H[a * 5 + b] = h;
            jr.S[a * 5 + b] = sv;
        }
    static const int P[4] = {0, 2, 3, 4};
    double Cn[25] = {0}, Hi[25] = {0}, C[25] = {0};
    const double nobs = js.n;
    int ok = ne > 0.5 && no > 0.5 && isfinite(var_o) && var_o >= 0 && nobs > 5 &&
             sandwich(&jr, P, 4, kappa * nobs / (nobs - 4), Cn, Hi);
    if (ok) {
        /* phi and Omega follow the tilt o: d(phi, Omega) = -H_PP^-1 H_Po o */
        double b[5] = {0};
        for (int i = 0; i < 4; ++i)
            for (int k = 0; k < 4; ++k)
                b[P[i]] += Hi[P[i] * 5 + P[k]] * jr.H[P[k] * 5 + 1];
        for (int i = 0; i < 4; ++i) {
            for (int j = 0; j < 4; ++j)
                Cn[P[i] * 5 + P[j]] += b[P[i]] * b[P[j]] * var_o;
            Cn[P[i] * 5 + 1] = Cn[1 * 5 + P[i]] = -b[P[i]] * var_o;
        }
        Cn[6] = var_o;
        for (int a = 0; a < 5; ++a)
            for (int c = 0; c < 5; ++c) {
                double v = 0;
                for (int i = 0; i < 5; ++i)
                    for (int j = 0; j < 5; ++j)
                        v += R[a * 5 + i] * Cn[i * 5 + j] * R[c * 5 + j];
                C[a * 5 + c] = v;
            }
    }
    if (!ok || !(C[0] + C[6] <= FM_PI * FM_PI) || js.weak) {
        memset(C, 0, sizeof C);
        cap_t_block(C);
        if (!(nobs > 3 && sandwich(&js, IDX_OMEGA, 3, kappa * nobs / (nobs - 3), C, NULL)))
            C[12] = C[18] = C[24] = FM_OMEGA_UNDETERMINED;
    }
    finish(out, C, 1, js.sepx, js.sw - 5, kappa);
    return FM_OK;
}
