/* bh.c - the Bruss & Horn (1983) estimators solved from the moments of one
 * pass (kernels/moments.cl), the depth-sign orientation of T ([BH] eq. 34 /
 * 73), and the Lagrange average of section 3.4 (a pass of its own). */
#include <float.h>
#include <math.h>
#include <string.h>

#include "passes.h"

#define MO(i, j) fm__mono(i, j)

/* Relative eigenvalue resolution of matrices summed from float32 per-pixel
 * terms: below this, two eigenvalues (or one and zero) cannot be told apart. */
#define FM_EIG_RESOLUTION (32 * FLT_EPSILON)

/* [BH] section 3.3: minimise g(T) = T^T G T (eq. 37, 42) over unit T: the
 * eigenvector of the smallest eigenvalue of G (eq. 40) with the six moments
 * a..f of eq. 38. The ratio of the largest to the smallest eigenvalue is the
 * paper's confidence measure (end of section 3.3). */
fm_status fm__bh_translation(const fm_moments *m, fm_motion *out)
{
    double G[9], vals[3], vecs[9];
    fm__sym3_unpack(m->G, G);
    fm_status s = fm__sym3_eigen(G, vals, vecs);
    if (s != FM_OK)
        return s;
    if (!(vals[2] > 0))
        return fm__fail(FM_ERR_DEGENERATE,
                        "the flow is zero at every one of the %lld valid pixels: the "
                        "translation direction is undefined",
                        (long long)m->n_valid);
    /* Two (near-)equal smallest eigenvalues: every direction in the plane of
     * their eigenvectors fits equally well ([BH] eq. 46 discussion). The
     * moments carry float32 rounding (relative ~FLT_EPSILON), so eigenvalue
     * gaps below that, relative to the largest, are indistinguishable. */
    if (vals[1] - vals[0] <= FM_EIG_RESOLUTION * vals[2])
        return fm__fail(FM_ERR_DEGENERATE,
                        "the two smallest eigenvalues of G are equal (%.6g, %.6g; largest "
                        "%.6g): the translation is only known to lie in a plane; too few "
                        "independent flow directions (%lld valid pixels)",
                        vals[0], vals[1], vals[2], (long long)m->n_valid);
    const double T[3] = {vecs[0], vecs[3], vecs[6]};
    fm__orient(m, T, out); /* omega is 0: pure translation */
    memcpy(out->eigenvalues, vals, sizeof vals);
    memcpy(out->eigenvectors, vecs, sizeof vecs);
    out->condition = fm__condition(vals);
    out->residual = fmax(vals[0], 0.0) / (double)m->n_valid;
    return FM_OK;
}

/* The matrix M of [BH] eq. 66-67 from the geometric moments of the valid
 * pixels (not the closed form eq. 71 of a full rectangle). */
static void rotation_matrix(const fm_moments *m, double M[9])
{
    const double *g = m->geom;
    const double a = g[MO(2, 2)] + g[0] + 2 * g[MO(0, 2)] + g[MO(0, 4)];
    const double b = g[0] + 2 * g[MO(2, 0)] + g[MO(4, 0)] + g[MO(2, 2)];
    const double c = g[MO(2, 0)] + g[MO(0, 2)];
    const double d = -(g[MO(3, 1)] + g[MO(1, 3)] + 2 * g[MO(1, 1)]);
    const double e = -g[MO(0, 1)];
    const double f = -g[MO(1, 0)];
    const double packed[6] = {a, b, c, d, e, f};
    fm__sym3_unpack(packed, M);
}

void fm__rotation_normal(const fm_moments *m, double M[9], double n[3])
{
    const double *fu = m->flow_u, *fv = m->flow_v;
    rotation_matrix(m, M);
    n[0] = fu[MO(1, 1)] + fv[MO(0, 2)] + fv[0];
    n[1] = -(fu[MO(2, 0)] + fu[0] + fv[MO(1, 1)]);
    n[2] = fu[MO(0, 1)] - fv[MO(1, 0)];
}

/* [BH] section 4: pure rotation. Least squares over the ML_2 norm
 * (eq. 63) gives M Omega = n (eq. 66-69) with n of eq. 68; Omega = M^-1 n
 * (eq. 70). */
fm_status fm__bh_rotation(const fm_moments *m, fm_motion *out)
{
    const double *fu = m->flow_u, *fv = m->flow_v;
    double M[9], vals[3], vecs[9], w[3];
    rotation_matrix(m, M);
    const double n[3] = {fu[MO(1, 1)] + fv[MO(0, 2)] + fv[0],
                         -(fu[MO(2, 0)] + fu[0] + fv[MO(1, 1)]),
                         fu[MO(0, 1)] - fv[MO(1, 0)]};
    fm_status s = fm__sym3_eigen(M, vals, vecs);
    if (s != FM_OK)
        return s;
    /* M is singular only when the valid pixels do not span the image plane
     * (e.g. a single pixel); as the field of view narrows rotation about the
     * optical axis becomes ill conditioned (end of [BH] section 4). */
    if (!(vals[0] > FM_EIG_RESOLUTION * vals[2]))
        return fm__fail(FM_ERR_DEGENERATE,
                        "the rotation matrix M is singular (eigenvalues %.3g, %.3g, %.3g): "
                        "the %lld valid pixels do not determine all three rotation components",
                        vals[0], vals[1], vals[2], (long long)m->n_valid);
    if ((s = fm__solve3(M, n, w)) != FM_OK)
        return s;
    memcpy(out->omega, w, sizeof w);
    memcpy(out->eigenvalues, vals, sizeof vals);
    memcpy(out->eigenvectors, vecs, sizeof vecs);
    out->condition = fm__condition(vals);
    /* sum |u - B Omega|^2 = sum |u|^2 - Omega . n at the optimum; |u|^2 is
     * G11 + G22. Rounding can push an exact fit below zero. */
    const double sse = m->G[0] + m->G[1] - (w[0] * n[0] + w[1] * n[1] + w[2] * n[2]);
    out->residual = fmax(sse, 0.0) / (double)m->n_valid;
    out->flags = FM_FLAG_HAS_OMEGA;
    return FM_OK;
}

/* The end of [BH] section 3.3: other constraints on T than |T| = 1.
 * W = 1: g(U, V, 1) is minimised by the linear equations
 *   [a d; d b] (U, V) = -(f, e).
 * U^2 + V^2 = 1: W = -(f U + e V) / c minimises g for given (U, V), and
 * (U, V) is the smallest eigenvector of the 2x2 matrix
 *   [a d; d b] - (f, e)(f, e)^T / c
 * (the quadratic equation the paper mentions). Both then return T
 * normalised; they depend on the orientation of the axes. */
static fm_status translation_common(const fm_moments *m, const double T[3], fm_motion *out)
{
    double t[3] = {T[0], T[1], T[2]}, G[9];
    const double n = sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
    if (!(n > 0) || !isfinite(n))
        return fm__fail(FM_ERR_DEGENERATE, "the constrained translation is not finite");
    for (int i = 0; i < 3; ++i)
        t[i] /= n;
    fm__orient(m, t, out);
    fm__sym3_unpack(m->G, G);
    fm_status s = fm__sym3_eigen(G, out->eigenvalues, out->eigenvectors);
    if (s != FM_OK)
        return s;
    out->condition = fm__condition(out->eigenvalues);
    double g = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            g += out->T[i] * G[i * 3 + j] * out->T[j];
    out->residual = fmax(g, 0.0) / (double)m->n_valid;
    return FM_OK;
}

fm_status fm__bh_translation_wz(const fm_moments *m, fm_motion *out)
{
    const double a = m->G[0], b = m->G[1], d = m->G[3], e = m->G[4], f = m->G[5];
    const double det = a * b - d * d;
    if (!(det > FM_EIG_RESOLUTION * (a * b)) || !(a + b > 0))
        return fm__fail(FM_ERR_DEGENERATE,
                        "the W = 1 system is singular: the flow does not determine U, V");
    const double T[3] = {(-f * b + e * d) / det, (-e * a + f * d) / det, 1.0};
    return translation_common(m, T, out);
}

fm_status fm__bh_translation_uv(const fm_moments *m, fm_motion *out)
{
    const double a = m->G[0], b = m->G[1], c = m->G[2], d = m->G[3], e = m->G[4], f = m->G[5];
    if (!(c > 0))
        return fm__fail(FM_ERR_DEGENERATE, "the moment c of eq. 38 is zero: W is undetermined");
    const double p = a - f * f / c, q = b - e * e / c, r = d - f * e / c;
    /* smallest eigenvector of [p r; r q] */
    const double mean = 0.5 * (p + q), diff = 0.5 * (p - q);
    const double lam = mean - sqrt(diff * diff + r * r);
    double U, V;
    if (fabs(p - lam) >= fabs(q - lam)) {
        U = -r; V = p - lam;
    } else {
        U = q - lam; V = -r;
    }
    const double n = sqrt(U * U + V * V);
    if (!(n > 0)) {
        U = 1; V = 0;
    } else {
        U /= n; V /= n;
    }
    const double T[3] = {U, V, -(f * U + e * V) / c};
    return translation_common(m, T, out);
}

double fm__depth_sign_sum(const fm_moments *m, const double T[3], const double w[3])
{
    /* sum alpha (u - u_r) + beta (v - v_r), alpha = -U + xW, beta = -V + yW,
     * u_r, v_r of [BH] eq. 8; the rotational part from the geometric sums */
    const double *g = m->geom, *fu = m->flow_u, *fv = m->flow_v;
    const double U = T[0], V = T[1], W = T[2], A = w[0], B = w[1], C = w[2];
    const double lin = -U * fu[0] + W * fu[MO(1, 0)] - V * fv[0] + W * fv[MO(0, 1)];
    const double rot_u = -U * (A * g[MO(1, 1)] - B * g[0] - B * g[MO(2, 0)] + C * g[MO(0, 1)]) +
                         W * (A * g[MO(2, 1)] - B * g[MO(1, 0)] - B * g[MO(3, 0)] +
                              C * g[MO(1, 1)]);
    const double rot_v = -V * (A * g[0] + A * g[MO(0, 2)] - B * g[MO(1, 1)] - C * g[MO(1, 0)]) +
                         W * (A * g[MO(0, 1)] + A * g[MO(0, 3)] - B * g[MO(1, 2)] -
                              C * g[MO(1, 1)]);
    return lin - rot_u - rot_v;
}

void fm__orient(const fm_moments *m, const double T[3], fm_motion *out)
{
    const double s = fm__depth_sign_sum(m, T, out->omega);
    const double sg = s < 0 ? -1.0 : 1.0;
    for (int i = 0; i < 3; ++i)
        out->T[i] = sg * T[i];
    if (s == 0)
        out->flags |= FM_FLAG_SIGN_UNCERTAIN;
    out->flags |= FM_FLAG_HAS_T;
}

/* ---- [BH] section 3.4 -------------------------------------------------- */
fm_status fm__bh_lagrange(fm_plan *p, const fm_moments *m, fm_motion *out)
{
    const double a = m->G[0], b = m->G[1], c = m->G[2], d = m->G[3], e = m->G[4], f = m->G[5];
    /* adj(G), packed 11 22 33 12 23 13 (the cofactors of eq. 57 and 60) */
    double adj[6] = {b * c - e * e, a * c - f * f, a * b - d * d,
                     e * f - c * d, d * f - a * e, d * e - b * f};
    double amax = 0;
    for (int i = 0; i < 6; ++i)
        amax = fmax(amax, fabs(adj[i]));
    if (!(amax > 0) || !isfinite(amax))
        return fm__fail(FM_ERR_DEGENERATE,
                        "adj(G) vanishes (G has rank < 2): the flow does not determine the "
                        "translation (%lld valid pixels)", (long long)m->n_valid);
    const double an[6] = {adj[0] / amax, adj[1] / amax, adj[2] / amax,
                          adj[3] / amax, adj[4] / amax, adj[5] / amax};
    double sum[FM_NLG];
    fm_status s = fm__pass_lagrange(p, &p->field, an, sum);
    if (s != FM_OK)
        return s;
    const double n = sqrt(sum[1] * sum[1] + sum[2] * sum[2] + sum[3] * sum[3]);
    if (!(sum[0] > 0) || !(n > 0))
        return fm__fail(FM_ERR_DEGENERATE, "no pixel gives a Lagrange solution");
    for (int i = 0; i < 3; ++i)
        out->T[i] = sum[i + 1] / n;
    out->flags |= FM_FLAG_HAS_T;
    double G[9];
    fm__sym3_unpack(m->G, G);
    if ((s = fm__sym3_eigen(G, out->eigenvalues, out->eigenvectors)) != FM_OK)
        return s;
    out->condition = fm__condition(out->eigenvalues);
    double tgt = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            tgt += out->T[i] * G[i * 3 + j] * out->T[j];
    out->residual = fmax(tgt, 0.0) / (double)m->n_valid;
    return FM_OK;
}
