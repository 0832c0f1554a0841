/* covariance.cl - the sums of the first-order (sandwich) covariance of an
 * estimate, and the residual correlations that inflate it.
 *
 * fm_jacobian: for the final motion (T, Omega) of an estimator, the residual
 * e of the estimator's own objective at every valid pixel and its Jacobian
 * J = de/d(t1, t2, Omega_x, Omega_y, Omega_z), t1, t2 the tangent-plane
 * coordinates of T along e1, e2 (libflowmotion/src/covariance.c). With the
 * flow residual r = u - B Omega ([BH] eq. 8) and a = A T (both papers' model
 * u = (1/Z) A T + B Omega, A = [[-1, 0, x], [0, -1, y]]), a x r = a_x r_y -
 * a_y r_x is the flow across A T, which no depth can explain:
 *   obj 0, 1  ML_2 ([BH] eq. 17, [EB] eq. 14): e = (a x r) / |a|,
 *             de/dt_k = ((A e_k) x r) / |a| - e (a . A e_k) / |a|^2,
 *             de/dOmega_j = -(a x B_j) / |a|  (B_j the j-th column of B);
 *   obj 2, 3  ML_ab ([BH] eq. 72-74): e = a x r, de/dt_k = (A e_k) x r,
 *             de/dOmega_j = -(a x B_j);
 *   obj 4     rotation ([BH] eq. 63-70): the 2-D residual r, J = -B (two
 *             rows per pixel), linear;
 *   obj 1, 3 are the translation-only forms: the host passes Omega = 0 and
 *             only the T block is used (the Omega columns are left zero).
 * Pixels of weight 0 are skipped, and so are those within 2 pixels of the
 * focus of expansion, |A T|^2 < amin2 = 4 T_z^2 / (fx fy) (|A T| is T_z times
 * the normalised distance to it; the host passes amin2, at least 1e-12):
 * their translational flow is below any noise, and their ML_2 Jacobian,
 * (flow along A T) / |A T|, is noise over a vanishing |A T| - one pixel
 * 0.05 px from the focus outweighed a 96 x 96 image in H (subspace-optimized
 * on-axis: 91% coverage, 94-96% without them). Their share of the
 * information on T is negligible (of the order of 1 / n).
 *
 * Output per row (FM_NCOV doubles): count, sum w, sum w e^2 (objective
 * units), sum w e_px^2 (the flow across A T in pixels, sqrt(fx fy) scale;
 * rotation: |r|^2 in pixels, both components), H = sum w J J^T (15, the
 * upper triangle of the 5 x 5 row by row), S = sum w^2 g g^T with g = e J
 * (rotation: g = -B^T r, the pixel's whole score) (15), then N (3: 11, 12,
 * 22 of the T block), the part of H_TT that the flow noise itself
 * contributes: de/dt is linear in the flow, and with isotropic noise of
 * variance sigma_i^2 = e^2 / |grad_u e|^2 at the pixel its expected share of
 * J_a J_b is sigma_i^2 (grad_u J_a . grad_u J_b) (ML_2: grad_u J_k = the
 * part of (A e_k)^perp across a^perp, over |a|; ML_ab: (A e_k)^perp, with
 * |grad_u e| = |a|). H - N estimates the information of the translational
 * signal alone: without one (a pure rotation) it is not positive and T is
 * reported undetermined instead of "known to 1/sqrt(n) rad". Last, sum w
 * (flow along A T)^2 / |A T|^2 (normalised; with the flow across, sum w
 * e_px^2 / px2, the translation evidence of the weighted pixels), and the
 * gradient sum w e J (5; rotation: sum w g over the Omega slots), for a
 * Gauss-Newton step from (T, Omega) (subspace.c's pixel check). Each pixel's
 * residual sqrt(w) e (pixels; NaN where unused) goes to res for fm_lagcorr.
 * All arithmetic in double (the sums feed an inverse), four pixels at a
 * time (double4: no 512-bit values cross a call on AVX2, see common.cl).
 * Large fields: the sums come from every sum_step-th row only (the host
 * scales them by the sampling; row sums_row / sum_step of partial), while
 * every row writes its residuals (the correlations need whole columns).
 * gn = 1 (a Gauss-Newton step, general.c / subspace.c): only the sums the
 * step needs (H, N, the gradient; S left zero), no residual image, and the
 * rows outside the sampled ones do nothing. */
#define FM_NCOV 43

/* A row outside the sampled ones: its residuals only, in float (they feed
 * correlations, not sums), as fm_jacobian writes them. */
inline void fm_residual_row(__global const float *frow, __global const uchar *mrow,
                            int has_mask, int width, __global const float *wrow, int has_wts,
                            __global const float *xt, float y, float ifx, float ify, float4 T,
                            float4 om, int ml2, int rot, float px, float amin2,
                            __global float *rrow)
{
    const float bu2 = y, bv0 = 1.f + y * y, ay = -T.y + y * T.z;
    const float4 nanf = as_float4((uint4)0x7fc00000u);
    const int wv = width & ~3;
    for (int c0 = 0; c0 < wv; c0 += 4) {
        const float8 f = vload8(0, frow + 2 * c0);
        int4 ok = (as_int4(as_uint4(f.even) & 0x7fffffffu) <= (int)FM_LIMIT_BITS) &
                  (as_int4(as_uint4(f.odd) & 0x7fffffffu) <= (int)FM_LIMIT_BITS);
        if (has_mask)
            ok &= convert_int4(vload4(0, mrow + c0)) != 0;
        const float4 w = has_wts ? vload4(0, wrow + c0) : (float4)1.f;
        ok &= w > 0.f;
        const float4 x = vload4(0, xt + c0);
        const float4 u = (ok ? f.even : (float4)0.f) * ifx, v = (ok ? f.odd : (float4)0.f) * ify;
        const float4 rx = u - (x * y * om.x - (1.f + x * x) * om.y + bu2 * om.z);
        const float4 ry = v - (bv0 * om.x - x * y * om.y - x * om.z);
        float4 r;
        if (rot) {
            r = (rx / ifx + ry / ify) * (float)M_SQRT1_2;
        } else {
            const float4 ax = -T.x + x * T.z, n2 = ax * ax + ay * ay;
            ok &= n2 >= amin2;
            const float4 c = ax * ry - ay * rx;
            r = ml2 ? c * rsqrt(ok ? n2 : (float4)1.f) * px : c;
        }
        vstore4(ok ? sqrt(ok ? w : (float4)0.f) * r : nanf, 0, rrow + c0);
    }
    for (int col = wv; col < width; ++col) { /* the ragged end */
        const float fu = frow[2 * col], fv = frow[2 * col + 1];
        const float w = has_wts ? wrow[col] : 1.f;
        int ok = fm_flow_valid(fu, fv) && (!has_mask || mrow[col] != 0) && w > 0.f;
        const float x = xt[col], u = ok ? fu * ifx : 0.f, v = ok ? fv * ify : 0.f;
        const float rx = u - (x * y * om.x - (1.f + x * x) * om.y + bu2 * om.z);
        const float ry = v - (bv0 * om.x - x * y * om.y - x * om.z);
        float r;
        if (rot) {
            r = (rx / ifx + ry / ify) * (float)M_SQRT1_2;
        } else {
            const float ax = -T.x + x * T.z, n2 = ax * ax + ay * ay;
            ok = ok && n2 >= amin2;
            const float c = ax * ry - ay * rx;
            r = ml2 ? c * rsqrt(ok ? n2 : 1.f) * px : c;
        }
        rrow[col] = ok ? sqrt(w) * r : as_float(0x7fc00000u);
    }
}

inline void fm_jacobian_row(__global const float *flow, __global const uchar *mask, int has_mask,
                            int width, int height, fm_cam cam, double4 T, double4 om,
                            double4 e1, double4 e2, int obj, __global const float *wts,
                            int has_wts, __global const float *xt, double px2, int sum_step,
                            double amin2, const int gn, __global float *res,
                            __global double *partial)
{
    const int row = get_global_id(0);
    if (row >= height)
        return;
    const int sums = row % sum_step == 0;
    if (gn && !sums)
        return; /* a Gauss-Newton step: no residual image */
    const double y = fm_norm_y(row, cam);
    const double ifx = cam.inv_fx, ify = cam.inv_fy, px = sqrt(px2);
    const int ml2 = obj == 0 || obj == 1, rot = obj == 4, trans = obj == 1 || obj == 3;
    if (!sums) {
        fm_residual_row(flow + (size_t)row * width * 2, mask + (size_t)row * width, has_mask,
                        width, wts + (size_t)row * width, has_wts, xt, (float)y, (float)ifx,
                        (float)ify, convert_float4(T), convert_float4(om), ml2, rot, (float)px,
                        (float)amin2, res + (size_t)row * width);
        return;
    }
    /* the parts of a = A T, A e1, A e2 and B that are constant along the row */
    const double ay = -T.y + y * T.z, d1y = -e1.y + y * e1.z, d2y = -e2.y + y * e2.z;
    const double bu2 = y, bv0 = 1.0 + y * y;
    double4 acc[FM_NCOV];
    for (int i = 0; i < FM_NCOV; ++i)
        acc[i] = (double4)0.0;
    __global const float *frow = flow + (size_t)row * width * 2;
    __global const uchar *mrow = mask + (size_t)row * width;
    __global const float *wrow = wts + (size_t)row * width;
    __global float *rrow = res + (size_t)row * width;
    for (int c0 = 0; c0 < width; c0 += 4) {
        float8 f;
        float4 xf, wf;
        int4 ok;
        if (c0 + 4 <= width) {
            f = vload8(0, frow + 2 * c0);
            xf = vload4(0, xt + c0);
            ok = (as_int4(as_uint4(f.even) & 0x7fffffffu) <= (int)FM_LIMIT_BITS) &
                 (as_int4(as_uint4(f.odd) & 0x7fffffffu) <= (int)FM_LIMIT_BITS);
            if (has_mask)
                ok &= convert_int4(vload4(0, mrow + c0)) != 0;
            wf = has_wts ? vload4(0, wrow + c0) : (float4)1.f;
        } else { /* the ragged end: pad with unused pixels */
            float fa[8], xa[4], wa[4];
            int oa[4];
            for (int j = 0; j < 4; ++j) {
                const int col = c0 + j, in = col < width;
                fa[2 * j] = in ? frow[2 * col] : 0.f;
                fa[2 * j + 1] = in ? frow[2 * col + 1] : 0.f;
                xa[j] = in ? xt[col] : 0.f;
                wa[j] = in && has_wts ? wrow[col] : 1.f;
                oa[j] = in && fm_flow_valid(fa[2 * j], fa[2 * j + 1]) &&
                        (!has_mask || mrow[col] != 0) ? -1 : 0;
            }
            f = vload8(0, fa);
            xf = vload4(0, xa);
            wf = vload4(0, wa);
            ok = vload4(0, oa);
        }
        const double4 x = convert_double4(xf);
        /* weights: NaN or negative count as 0 */
        const double4 w0 = convert_double4(wf);
        long4 use = convert_long4(ok) & (w0 > 0.0);
        const double4 w = use ? w0 : (double4)0.0;
        const double4 u = convert_double4(ok ? f.even : (float4)0.f) * ifx;
        const double4 v = convert_double4(ok ? f.odd : (float4)0.f) * ify;
        /* the columns of B ([BH] eq. 8) */
        const double4 bu0 = x * y, bu1 = -(1.0 + x * x), bv1 = -x * y, bv2 = -x;
        const double4 rx = u - (bu0 * om.x + bu1 * om.y + bu2 * om.z);
        const double4 ry = v - (bv0 * om.x + bv1 * om.y + bv2 * om.z);
        double4 J[5], e2sum, epx2, rk, n11 = 0.0, n12 = 0.0, n22 = 0.0, along = 0.0, er = 0.0;
        if (rot) {
            /* H = sum w B^T B (both rows of B) and S through the pixel's
             * score -B^T r, below */
            e2sum = rx * rx + ry * ry;
            epx2 = rx * rx / (ifx * ifx) + ry * ry / (ify * ify);
            rk = (rx / ifx + ry / ify) * M_SQRT1_2;
        } else {
            const double4 ax = -T.x + x * T.z;
            const double4 n2 = ax * ax + ay * ay;
            use &= n2 >= amin2;
            const double4 inv = use ? 1.0 / sqrt(use ? n2 : (double4)1.0) : (double4)0.0;
            const double4 c = ax * ry - ay * rx;
            const double4 d1x = -e1.x + x * e1.z, d2x = -e2.x + x * e2.z;
            const double4 c1 = d1x * ry - d1y * rx, c2 = d2x * ry - d2y * rx;
            const double4 ep = c * inv; /* the flow across A T, normalised */
            along = (ax * rx + ay * ry) * inv;
            const double4 e = ml2 ? ep : (use ? c : (double4)0.0);
            er = e;
            e2sum = e * e;
            epx2 = ep * ep * px2;
            rk = e * (ml2 ? px : 1.0);
            if (!sums) {
                /* residuals only */
            } else if (ml2) {
                const double4 q = inv * inv;
                J[0] = c1 * inv - e * (ax * d1x + ay * d1y) * q;
                J[1] = c2 * inv - e * (ax * d2x + ay * d2y) * q;
            } else {
                J[0] = use ? c1 : (double4)0.0;
                J[1] = use ? c2 : (double4)0.0;
            }
            if (!sums) {
            } else if (trans) {
                J[2] = J[3] = J[4] = (double4)0.0;
            } else {
                const double4 s = ml2 ? inv : (use ? (double4)1.0 : (double4)0.0);
                J[2] = -(ax * bv0 - ay * bu0) * s;
                J[3] = -(ax * bv1 - ay * bu1) * s;
                J[4] = -(ax * bv2 - ay * bu2) * s;
            }
            /* the noise's share of H_TT (see above); v^perp = (-v_y, v_x) */
            if (!sums) {
            } else if (ml2) {
                const double4 q1 = (ax * d1x + ay * d1y) * inv * inv;
                const double4 q2 = (ax * d2x + ay * d2y) * inv * inv;
                const double4 g1x = (-d1y + ay * q1) * inv, g1y = (d1x - ax * q1) * inv;
                const double4 g2x = (-d2y + ay * q2) * inv, g2y = (d2x - ax * q2) * inv;
                const double4 ee = e * e;
                n11 = ee * (g1x * g1x + g1y * g1y);
                n12 = ee * (g1x * g2x + g1y * g2y);
                n22 = ee * (g2x * g2x + g2y * g2y);
            } else {
                const double4 s2 = e * e * inv * inv;
                n11 = s2 * (d1x * d1x + d1y * d1y);
                n12 = s2 * (d1x * d2x + d1y * d2y);
                n22 = s2 * (d2x * d2x + d2y * d2y);
            }
        }
        const double4 wu = use ? w : (double4)0.0;
        acc[0] += use ? (double4)1.0 : (double4)0.0;
        acc[1] += wu;
        acc[2] += wu * e2sum;
        acc[3] += wu * epx2;
        if (!sums) {
        } else if (rot) {
            /* Omega slots 2..4 only (packed indices of (2,2) (2,3) (2,4) (3,3)
             * (3,4) (4,4): 9 10 11 12 13 14); the T rows stay zero */
            const double4 Bu[3] = {bu0, bu1, (double4)bu2}, Bv[3] = {(double4)bv0, bv1, bv2};
            double4 gg[3];
#pragma unroll
            for (int a = 0; a < 3; ++a)
                gg[a] = -(Bu[a] * rx + Bv[a] * ry);
            const double4 w2 = wu * wu;
            int k = 9;
#pragma unroll
            for (int a = 0; a < 3; ++a)
#pragma unroll
                for (int b = a; b < 3; ++b, ++k) {
                    acc[4 + k] += wu * (Bu[a] * Bu[b] + Bv[a] * Bv[b]);
                    acc[19 + k] += w2 * gg[a] * gg[b];
                }
#pragma unroll
            for (int a = 0; a < 3; ++a)
                acc[40 + a] += wu * gg[a];
        } else if (trans) {
            /* T slots only: (0,0) (0,1) (1,1) = packed 0, 1, 5 */
            const double4 we2 = wu * wu * e2sum;
            const double4 j00 = J[0] * J[0], j01 = J[0] * J[1], j11 = J[1] * J[1];
            acc[4] += wu * j00; acc[5] += wu * j01; acc[9] += wu * j11;
            if (!gn) {
                acc[19] += we2 * j00; acc[20] += we2 * j01; acc[24] += we2 * j11;
            }
            acc[34] += wu * n11;
            acc[35] += wu * n12;
            acc[36] += wu * n22;
            acc[37] += wu * along * along;
            acc[38] += wu * er * J[0];
            acc[39] += wu * er * J[1];
        } else {
            const double4 we2 = wu * wu * e2sum;
            int k = 0;
#pragma unroll
            for (int a = 0; a < 5; ++a)
#pragma unroll
                for (int b = a; b < 5; ++b, ++k) {
                    const double4 jj = J[a] * J[b];
                    acc[4 + k] += wu * jj;
                    if (!gn)
                        acc[19 + k] += we2 * jj;
                }
            acc[34] += wu * n11;
            acc[35] += wu * n12;
            acc[36] += wu * n22;
            acc[37] += wu * along * along;
#pragma unroll
            for (int a = 0; a < 5; ++a)
                acc[38 + a] += wu * er * J[a];
        }
        /* the residual image for the correlation pass */
        const float4 rf = convert_float4(use ? sqrt(wu) * rk : (double4)0.0);
        const float4 nanf = as_float4((uint4)0x7fc00000u);
        const float4 out = convert_int4(use) != 0 ? rf : nanf;
        if (gn) {
        } else if (c0 + 4 <= width) {
            vstore4(out, 0, rrow + c0);
        } else {
            float oa[4];
            vstore4(out, 0, oa);
            for (int j = 0; c0 + j < width; ++j)
                rrow[c0 + j] = oa[j];
        }
    }
    if (!sums)
        return;
    __global double *o = partial + (size_t)(row / sum_step) * FM_NCOV;
    for (int i = 0; i < FM_NCOV; ++i)
        o[i] = (acc[i].s0 + acc[i].s1) + (acc[i].s2 + acc[i].s3);
}

/* the covariance's pass and the Gauss-Newton step's (gn, a constant: the
 * compiler drops what the step does not need) from one body */
#define FM_JACOBIAN_KERNEL(name, gn)                                                           \
    __kernel void name(__global const float *flow, __global const uchar *mask, int has_mask,   \
                       int width, int height, fm_cam cam, double4 T, double4 om, double4 e1,   \
                       double4 e2, int obj, __global const float *wts, int has_wts,            \
                       __global const float *xt, double px2, int sum_step, double amin2,       \
                       __global float *res, __global double *partial)                          \
    {                                                                                          \
        fm_jacobian_row(flow, mask, has_mask, width, height, cam, T, om, e1, e2, obj, wts,     \
                        has_wts, xt, px2, sum_step, amin2, gn, res, partial);                  \
    }
FM_JACOBIAN_KERNEL(fm_jacobian, 0)
FM_JACOBIAN_KERNEL(fm_gn_sums, 1)

/* fm_lagcorr: the correlation of the residual image res (NaN = unused) at
 * lags k in {1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64} pixels along the rows
 * and along the columns, for the variance inflation kappa of correlated
 * residuals (estimated flow is smooth: Horn-Schunck's residuals are
 * correlated over tens of pixels). One work-item per row_step-th row; per
 * row and lag, along x then along y: pairs, sum a b, sum a^2, sum b^2
 * (FM_NLAGROW doubles), float8 sums over blocks of 256 columns folded
 * into double (relative error below 32 FLT_EPSILON). */
#define FM_NLAGS 12
#define FM_NLAGROW (FM_NLAGS * 8)
__constant int fm_lags[FM_NLAGS] = {1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64};

/* not NaN, from the bits (as fm_flow_valid) */
#define FM_NOTNAN8(a) (as_int8(as_uint8(a) & 0x7fffffffu) <= 0x7f800000)

__kernel void fm_lagcorr(__global const float *res, int width, int height, int row_step,
                         __global double *partial)
{
    const int item = get_global_id(0), row = item * row_step;
    if (row >= height)
        return;
    __global const float *r0 = res + (size_t)row * width;
    __global double *o = partial + (size_t)item * FM_NLAGROW;
    for (int L = 0; L < FM_NLAGS; ++L) {
        const int k = fm_lags[L];
        for (int dir = 0; dir < 2; ++dir) {
            /* along x: (row, c) with (row, c + k); along y: with (row + k, c) */
            const int ncol = dir == 0 ? width - k : (row + k < height ? width : 0);
            __global const float *r1 = dir == 0 ? r0 + k : r0 + (size_t)k * width;
            double n = 0, ab = 0, aa = 0, bb = 0;
            const int nv = ncol > 0 ? ncol & ~7 : 0;
            /* float sums over blocks of 256 columns, folded into double */
            for (int cb = 0; cb < nv; cb += 256) {
                const int ce = min(cb + 256, nv);
                float8 n8 = 0.f, ab8 = 0.f, aa8 = 0.f, bb8 = 0.f;
                for (int c = cb; c < ce; c += 8) {
                    const float8 a = vload8(0, r0 + c), b = vload8(0, r1 + c);
                    const int8 both = FM_NOTNAN8(a) & FM_NOTNAN8(b);
                    const float8 a2 = both ? a : (float8)0.f, b2 = both ? b : (float8)0.f;
                    n8 += both ? (float8)1.f : (float8)0.f;
                    ab8 += a2 * b2;
                    aa8 += a2 * a2;
                    bb8 += b2 * b2;
                }
                n += FM_HSUM8(n8);
                ab += FM_HSUM8(ab8);
                aa += FM_HSUM8(aa8);
                bb += FM_HSUM8(bb8);
            }
            for (int c = nv; c < ncol; ++c) {
                const float a = r0[c], b = r1[c];
                if (a == a && b == b) {
                    n += 1;
                    ab += (double)a * b;
                    aa += (double)a * a;
                    bb += (double)b * b;
                }
            }
            __global double *q = o + (L * 2 + dir) * 4;
            q[0] = n; q[1] = ab; q[2] = aa; q[3] = bb;
        }
    }
}
