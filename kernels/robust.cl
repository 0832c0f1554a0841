/* robust.cl - the per-pixel passes of robust (IRLS) estimation and of
 * auto's model choice.
 *
 * For a motion (T, Omega) the residual of a pixel is its flow error
 * perpendicular to A T after the best depth (the quantity of [EB] eq. 14
 * and section 2.7, and of [BH]'s ML_2 norm):
 *   r = (A T) x (u - B Omega) / |A T| = (T . q - (K T) . Omega) / |A T|,
 *   K = |s|^2 I - s s^T,
 * in normalised units; NaN for invalid pixels and at the focus of expansion
 * (|A T| < 1e-6), where it is undefined. `mode` selects other quantities:
 *   FM_RES_FLOW (1)  the length of the flow after the rotation, |u - B Omega|
 *                    ([BH] eq. 8): the residual of the models without depth
 *                    (pure rotation, [BH] section 4, and no motion, Omega = 0);
 *   FM_RES_DEPTH_POSITIVE (2, with the default) the perpendicular residual
 *                    only where the depth of [EB] eq. 15 is positive,
 *                    (A T) . (u - B Omega) > 0, NaN elsewhere (cheirality);
 *   FM_RES_INVERSE_DEPTH (4) 1/Z = (A T) . (u - B Omega) / |A T|^2 (eq. 15).
 * Weights then follow from r and the robust scale sigma by the chosen
 * M-estimator (Cauchy, Huber, Tukey). */
#define FM_RES_FLOW 1
#define FM_RES_DEPTH_POSITIVE 2
#define FM_RES_INVERSE_DEPTH 4
/* One work-item per row (work-groups of one item, as kernels/moments.cl).
 * Each mode's loop runs eight pixels at a time (float8; the validity test
 * and loads of common.cl's FM_LOAD8) and the ragged end of the row one by
 * one, with the same operations in the same order per pixel: the vector
 * and the scalar forms give the same bits (FM_RESIDUAL8 / FM_RESIDUAL1). */
#define FM_ROT_U(X, Y) (omega.x * (X) * (Y) - omega.y * ((X) * (X) + 1.f) + omega.z * (Y))
#define FM_ROT_V(X, Y) (omega.x * ((Y) * (Y) + 1.f) - omega.y * (X) * (Y) - omega.z * (X))
/* the residuals of one row (frow, mrow) into rrow */
inline void fm_res_row(__global const float *frow, __global const uchar *mrow, int has_mask,
                            int width, float y, fm_cam cam, float4 T, float4 omega, int mode,
                            __global const float *xt, __global float *rrow)
{
    const float ifx = (float)cam.inv_fx, ify = (float)cam.inv_fy;
    const float nan = as_float(0x7fc00000u);
    /* rotational flow, [BH] eq. 8: u_r = a x y - b (1 + x^2) + c y,
     * v_r = a (1 + y^2) - b x y - c x */
    const float be = -T.y + y * T.z;
    const int wv = width & ~7;
    const int pos = (mode & FM_RES_DEPTH_POSITIVE) != 0;
    const float8 nan8 = (float8)nan;
    for (int c0 = 0; c0 < wv; c0 += 8) {
        float16 f;
        float8 x;
        int8 ok;
        FM_LOAD8(frow, mrow, has_mask, xt, c0, width, 8, f, x, ok);
        const float8 fu = f.even, fv = f.odd;
        float8 r;
        if (mode & FM_RES_FLOW) {
            const float8 du = fu * ifx - FM_ROT_U(x, y);
            const float8 dv = fv * ify - FM_ROT_V(x, y);
            r = select(nan8, sqrt(du * du + dv * dv), ok);
        } else if (mode & FM_RES_INVERSE_DEPTH) {
            const float8 du = fu * ifx - FM_ROT_U(x, y);
            const float8 dv = fv * ify - FM_ROT_V(x, y);
            const float8 al = -T.x + x * T.z, n2 = al * al + be * be;
            r = select(nan8, (al * du + be * dv) / n2, ok & (n2 >= 1e-12f));
        } else {
            const float8 u = fu * ifx, v = fv * ify;
            const float8 du = u - FM_ROT_U(x, y);
            const float8 dv = v - FM_ROT_V(x, y);
            const float8 al = -T.x + x * T.z;
            const float8 n = sqrt(al * al + be * be);
            /* across A T: (al dv - be du) / |A T| = (T . q - (K T) . Omega) / |A T| */
            const float8 rr = (al * dv - be * du) / n;
            if (pos)
                ok &= al * du + be * dv > 0.f;
            r = select(nan8, rr, ok & (n >= 1e-6f));
        }
        vstore8(r, 0, rrow + c0);
    }
    for (int col = wv; col < width; ++col) { /* the ragged end of the row */
        const float fu = frow[2 * col], fv = frow[2 * col + 1], x = xt[col];
        int ok = fm_flow_valid(fu, fv) & (!has_mask || mrow[col] != 0);
        if (mode & FM_RES_FLOW) {
            const float du = fu * ifx - FM_ROT_U(x, y);
            const float dv = fv * ify - FM_ROT_V(x, y);
            rrow[col] = ok ? sqrt(du * du + dv * dv) : nan;
        } else if (mode & FM_RES_INVERSE_DEPTH) {
            const float du = fu * ifx - FM_ROT_U(x, y);
            const float dv = fv * ify - FM_ROT_V(x, y);
            const float al = -T.x + x * T.z, n2 = al * al + be * be;
            rrow[col] = (ok && n2 >= 1e-12f) ? (al * du + be * dv) / n2 : nan;
        } else {
            const float u = fu * ifx, v = fv * ify;
            const float du = u - FM_ROT_U(x, y);
            const float dv = v - FM_ROT_V(x, y);
            const float al = -T.x + x * T.z;
            const float n = sqrt(al * al + be * be);
            const float r = (al * dv - be * du) / n;
            if (pos)
                ok &= al * du + be * dv > 0.f;
            rrow[col] = (ok && n >= 1e-6f) ? r : nan;
        }
    }
}
#undef FM_ROT_U
#undef FM_ROT_V

__kernel void fm_residuals(__global const float *flow,
                           __global const uchar *mask, int has_mask,
                           int width, int height, fm_cam cam,
                           float4 T, float4 omega, int mode, __global const float *xt,
                           __global float *res)
{
    const int row = get_global_id(0);
    if (row >= height)
        return;
    fm_res_row(flow + (size_t)row * width * 2, mask + (size_t)row * width, has_mask, width,
                    fm_norm_y(row, cam), cam, T, omega, mode, xt, res + (size_t)row * width);
}

/* loss: 1 Cauchy w = 1 / (1 + (r/(c s))^2); 2 Huber w = min(1, c s / |r|);
 * 3 Tukey w = (1 - (r/(c s))^2)^2 for |r| < c s, else 0; 4 (auto's inlier
 * set) w = 1 for |r| < c s, else 0. NaN -> 0. One work-item per
 * FM_WEIGHTS_BLOCK values, eight at a time (the loss is uniform: selects,
 * no branch per value); the host launches ceil(n / FM_WEIGHTS_BLOCK) items. */
#define FM_WEIGHTS_BLOCK 1024
inline float8 fm_weight8(float8 r, int loss, float cs)
{
    const float8 t = fabs(r) / cs;
    float8 w;
    if (loss == 1)
        w = 1.f / (1.f + t * t);
    else if (loss == 2)
        w = select(1.f / t, (float8)1.f, t <= 1.f);
    else if (loss == 4)
        w = select((float8)0.f, (float8)1.f, t < 1.f);
    else
        w = select((float8)0.f, (1.f - t * t) * (1.f - t * t), t < 1.f);
    return select((float8)0.f, w, isequal(r, r)); /* NaN -> 0 */
}

inline float fm_weight1(float r, int loss, float cs)
{
    float w = 0.f;
    if (r == r) { /* not NaN */
        const float t = fabs(r) / cs;
        if (loss == 1)
            w = 1.f / (1.f + t * t);
        else if (loss == 2)
            w = t <= 1.f ? 1.f : 1.f / t;
        else if (loss == 4)
            w = t < 1.f ? 1.f : 0.f;
        else
            w = t < 1.f ? (1.f - t * t) * (1.f - t * t) : 0.f;
    }
    return w;
}

/* the weights of res[0..n) into wts[0..n): eight at a time, the rest one by one */
inline void fm_weight_span(__global const float *res, int n, int loss, float cs,
                           __global float *wts)
{
    const int nv = n & ~7;
    for (int i = 0; i < nv; i += 8)
        vstore8(fm_weight8(vload8(0, res + i), loss, cs), 0, wts + i);
    for (int i = nv; i < n; ++i)
        wts[i] = fm_weight1(res[i], loss, cs);
}

__kernel void fm_weights(__global const float *res, int n, int loss, float cs,
                         __global float *wts)
{
    const int b = get_global_id(0) * FM_WEIGHTS_BLOCK;
    if (b >= n)
        return;
    fm_weight_span(res + b, min(FM_WEIGHTS_BLOCK, n - b), loss, cs, wts + b);
}

/* The median's bracket of one row of residuals: counts[0] += the |r| below
 * lo, counts[1] += those in [lo, hi), counts[2] += those not NaN, and the
 * |r| in [lo, hi) into sel from the place counts[1] had (the rows' order in
 * sel is that of the atomics, which no selection depends on). */
inline void fm_bracket_row(__global const float *rrow, int width, float lo, float hi,
                           volatile __global int *counts, __global float *sel)
{
    int8 nb8 = 0, ni8 = 0, nv8 = 0;
    const int wv = width & ~7;
    for (int i = 0; i < wv; i += 8) {
        const float8 a = fabs(vload8(0, rrow + i));
        nv8 -= isequal(a, a); /* -1 where true */
        nb8 -= isless(a, (float8)lo);
        ni8 -= isgreaterequal(a, (float8)lo) & isless(a, (float8)hi);
    }
    int nb = nb8.s0 + nb8.s1 + nb8.s2 + nb8.s3 + nb8.s4 + nb8.s5 + nb8.s6 + nb8.s7;
    int ni = ni8.s0 + ni8.s1 + ni8.s2 + ni8.s3 + ni8.s4 + ni8.s5 + ni8.s6 + ni8.s7;
    int nv = nv8.s0 + nv8.s1 + nv8.s2 + nv8.s3 + nv8.s4 + nv8.s5 + nv8.s6 + nv8.s7;
    for (int i = wv; i < width; ++i) {
        const float a = fabs(rrow[i]);
        nv += a == a;
        nb += a < lo;
        ni += a >= lo && a < hi;
    }
    atomic_add(counts, nb);
    atomic_add(counts + 2, nv);
    if (ni == 0)
        return;
    /* few values are in the bracket, about half are below it: the test is
     * made eight at a time and only the octets holding one branch */
    int m = atomic_add(counts + 1, ni);
    for (int i = 0; i < wv; i += 8) {
        const float8 a = fabs(vload8(0, rrow + i));
        const int8 in = isgreaterequal(a, (float8)lo) & isless(a, (float8)hi);
        const int4 in4 = in.lo | in.hi;
        const int2 in2 = in4.lo | in4.hi;
        if ((in2.x | in2.y) != 0) { /* any(in), folded: PoCL's any() branched per lane */
            float av[8];
            int iv[8];
            vstore8(a, 0, av);
            vstore8(in, 0, iv);
            for (int l = 0; l < 8; ++l)
                if (iv[l])
                    sel[m++] = av[l];
        }
    }
    for (int i = wv; i < width; ++i) {
        const float a = fabs(rrow[i]);
        if (a >= lo && a < hi)
            sel[m++] = a;
    }
}

/* One step of the robust fits' IRLS (robust.c) in one pass: per row, the
 * residuals of (T, Omega) in `mode` into res (as fm_residuals), their
 * weights for `loss` at cs = c sigma into wts (as fm_weights) and the
 * row's weighted moments into partial[row * FM_NMOM] (as fm_moments_w,
 * every sum when full, else those of the translation-only methods: the
 * same n, G and flow sums). The row is read from memory once and its
 * residuals and weights are still in cache when the next stage reads
 * them; each value is that of the separate kernels, bit for bit. lo < hi:
 * also the bracket of the median (fm_bracket_row) into counts and sel. */
__kernel void fm_irls(__global const float *flow, __global const uchar *mask, int has_mask,
                      int width, int height, fm_cam cam, float4 T, float4 omega, int mode,
                      __global const float *xt, __global const float *xs,
                      __global const float *yt, __global const float *ys,
                      __global float *res, int loss, float cs, __global float *wts, int full,
                      __global double *partial, float lo, float hi,
                      volatile __global int *counts, __global float *sel)
{
    const int row = get_global_id(0);
    if (row >= height)
        return;
    __global float *rrow = res + (size_t)row * width, *wrow = wts + (size_t)row * width;
    fm_res_row(flow + (size_t)row * width * 2, mask + (size_t)row * width, has_mask, width,
                    fm_norm_y(row, cam), cam, T, omega, mode, xt, rrow);
    if (lo < hi)
        fm_bracket_row(rrow, width, lo, hi, counts, sel);
    fm_weight_span(rrow, width, loss, cs, wrow);
    double acc[FM_NMOM];
    for (int k = 0; k < FM_NMOM; ++k)
        acc[k] = 0.0;
    if (full)
        fm_moments_row(flow, mask, has_mask, width, row, xt, xs, yt[row], ys[row], 1, wts, 1, 0,
                       width, acc);
    else
        fm_moments_row(flow, mask, has_mask, width, row, xt, xs, yt[row], ys[row], 0, wts, 1, 0,
                       width, acc);
    __global double *out = partial + (size_t)row * FM_NMOM;
    for (int k = 0; k < FM_NMOM; ++k)
        out[k] = acc[k];
}
