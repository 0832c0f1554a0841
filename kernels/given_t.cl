/* given_t.cl - the sums that, for one translation direction T, give the
 * least-squares rotation and the residual after it.
 *
 * With the twisted flow q ([EB] eq. 3) and s = (x, y, 1), the component of
 * the flow perpendicular to A T is (T . q) / |A T| and that of the
 * rotational flow B Omega is (K T) . Omega / |A T| with
 * K = |s|^2 I - s s^T (the twisted rotational flow is K Omega). So
 *   E(Omega) = sum_i w_i (T . q_i - (K_i T) . Omega)^2
 * is, for w = 1 / |A T|^2, the squared flow residual after the best depth
 * (eq. 15) -- the objective of [EB] section 2.7 and of [BH]'s ML_2 norm
 * (eq. 17) -- and its minimiser over Omega is [EB] eq. 14; for w = 1 it is
 * [BH] eq. 74 (the ML_ab norm of the general-motion case).
 *
 * Per-pixel weights (robust estimation, auto's inlier set): with weighted != 0
 * every pixel's w is multiplied by wts[pixel] (in [0, 1]).
 * Noise-corrected ML_2 (auto, c2 > 0): w = 1 / (|A T|^2 + c2) instead of
 * 1 / |A T|^2, i.e. the ML_2 residual down-weighted by |A T|^2 / (|A T|^2 + c2)
 * where the translational flow |A T| / Z is below the noise (c = sigma /
 * median(1/Z)); the host subtracts sigma^2 sum w |A T|^2 (the last sum), the
 * expected weighted noise, so that the objective's mean does not depend on T.
 *
 * Output per row (FM_NGT doubles): sum of the pixel weights (the count when
 * unweighted), S_tt = sum w t^2, b = sum w t k (3), H = sum w k k^T (6, packed
 * 11 22 33 12 23 13), with t = T . q, k = K T, and sum w |A T|^2.
 * Pixels where |A T|^2 < 1e-12 (the focus of expansion) carry no information
 * about the perpendicular component and are skipped when ml2 != 0.
 */
#define FM_NGT 12

/* Eight pixels at a time in double: the minimisations that call this pass
 * need E(T) smooth in T to well below float32 resolution near the optimum,
 * where E = S_tt - b . Omega cancels almost completely. */
inline void fm_given_t_rows(__global const float *flow,
                            __global const uchar *mask, int has_mask,
                            int width, int height, fm_cam cam,
                            double4 T, int ml2, __global const float *xt, int row_step,
                            __global const float *wts, int weighted, double c2,
                            __global double *partial)
{
    /* row_step > 1: every row_step-th row only, the cheap objective of the
     * coarse phase of the searches (general.c) */
    const int row = get_global_id(0) * row_step;
    if (row >= height)
        return;
    const double y = fm_norm_y(row, cam);
    const double ifx = cam.inv_fx, ify = cam.inv_fy;
    const double be_c = -T.y + y * T.z;
    double8 a0 = 0, a1 = 0, a2 = 0, a3 = 0, a4 = 0, a5 = 0, a6 = 0, a7 = 0, a8 = 0, a9 = 0,
            a10 = 0, a11 = 0;
    __global const float *frow = flow + (size_t)row * width * 2;
    __global const uchar *mrow = mask + (size_t)row * width;
    __global const float *wrow = wts + (size_t)row * width;
    for (int c0 = 0; c0 < width; c0 += 8) {
        float16 f;
        float8 xf, rw = (float8)1.f;
        int8 ok;
        /* the ragged end comes back as invalid lanes (common.cl) */
        FM_LOAD8(frow, mrow, has_mask, xt, c0, width, 8, f, xf, ok);
        if (weighted) {
            if (c0 + 8 <= width) {
                rw = vload8(0, wrow + c0);
            } else {  /* lanes past the row are invalid: their weight is unused */
                float wa[8];
                for (int j = 0; j < 8; ++j)
                    wa[j] = c0 + j < width ? wrow[c0 + j] : 1.f;
                rw = vload8(0, wa);
            }
        }
        /* 512-bit values through operators only (common.cl): a ? b : c is
         * select(c, b, a) lane by lane */
        const float8 uf = select((float8)0.f, f.even, ok), vf = select((float8)0.f, f.odd, ok);
        const double8 x = FM_CVT_D8(xf);
        const double8 u = FM_CVT_D8(uf) * ifx;
        const double8 v = FM_CVT_D8(vf) * ify;
        const double8 al = -T.x + x * T.z;
        const double8 n2 = al * al + be_c * be_c;
        long8 use = FM_CVT_L8(ok);
        double8 w = (double8)1.0;
        if (ml2) {
            use &= (n2 >= 1e-12);
            w = 1.0 / (use ? n2 + c2 : (double8)1.0);
        }
        const double8 pw = use ? FM_CVT_D8(rw) : (double8)0.0;
        w = use ? w * pw : (double8)0.0;
        const double8 t = T.x * v - T.y * u + T.z * (u * y - v * x);
        const double8 ss = x * x + (y * y + 1.0), sT = x * T.x + (y * T.y + T.z);
        const double8 k0 = ss * T.x - sT * x, k1 = ss * T.y - sT * y, k2 = ss * T.z - sT;
        const double8 wt = w * t;
        a0 += pw;
        a11 += w * n2;
        a1 += wt * t;
        a2 += wt * k0; a3 += wt * k1; a4 += wt * k2;
        const double8 wk0 = w * k0, wk1 = w * k1;
        a5 += wk0 * k0; a6 += wk1 * k1; a7 += w * k2 * k2;
        a8 += wk0 * k1; a9 += wk1 * k2; a10 += wk0 * k2;
    }
#define FM_HSUMD8(a) ((((a).s0 + (a).s1) + ((a).s2 + (a).s3)) + (((a).s4 + (a).s5) + ((a).s6 + (a).s7)))
    __global double *out = partial + (size_t)get_global_id(0) * FM_NGT;
    out[0] = FM_HSUMD8(a0); out[1] = FM_HSUMD8(a1); out[2] = FM_HSUMD8(a2);
    out[3] = FM_HSUMD8(a3); out[4] = FM_HSUMD8(a4); out[5] = FM_HSUMD8(a5);
    out[6] = FM_HSUMD8(a6); out[7] = FM_HSUMD8(a7); out[8] = FM_HSUMD8(a8);
    out[9] = FM_HSUMD8(a9); out[10] = FM_HSUMD8(a10); out[11] = FM_HSUMD8(a11);
}

__kernel void fm_given_t(__global const float *flow, __global const uchar *mask, int has_mask,
                         int width, int height, fm_cam cam, double4 T, int ml2,
                         __global const float *xt, int row_step, __global const float *wts,
                         int weighted, double c2, __global double *partial)
{
    fm_given_t_rows(flow, mask, has_mask, width, height, cam, T, ml2, xt, row_step, wts,
                    weighted, c2, partial);
}

/* Is the translation observable? For a motion (T, Omega), with
 * w = 1/|A T|^2 and the rotational flow removed, the flow ALONG A T is what
 * depth explains and the flow ACROSS it is the residual:
 *   along = sum w ((A T) . (u - B Omega))^2,  across = sum w (T . q - (K T) . Omega)^2.
 * weighted != 0: each pixel's terms also carry its weight wts[pixel] (auto,
 * robust estimation). Output per row (FM_NEV doubles): count, across, along. */
#define FM_NEV 3
__kernel void fm_evidence(__global const float *flow, __global const uchar *mask, int has_mask,
                          int width, int height, fm_cam cam, double4 T, double4 om,
                          __global const float *xt, int row_step, __global const float *wts,
                          int weighted, __global double *partial)
{
    /* a test, not an estimate: every row_step-th row is plenty */
    const int row = get_global_id(0) * row_step;
    if (row >= height)
        return;
    const double y = fm_norm_y(row, cam);
    const double be = -T.y + y * T.z;
    /* rotational flow, [BH] eq. 8, split into what varies along the row */
    const double ur0 = -om.y + om.z * y, urx = om.x * y, vr0 = om.x * (1.0 + y * y);
    double8 cnt = 0, across = 0, along = 0;
    __global const float *frow = flow + (size_t)row * width * 2;
    __global const uchar *mrow = mask + (size_t)row * width;
    __global const float *wrow = wts + (size_t)row * width;
    const int wv = width & ~7;
    for (int c0 = 0; c0 < wv; c0 += 8) {
        const float16 f = FM_VLOAD16(frow + 2 * c0);
        int8 ok = fm_valid8(f.even, f.odd);
        if (has_mask)
            ok &= convert_int8(vload8(0, mrow + c0)) != 0;
        const float8 xf = vload8(0, xt + c0);
        const float8 uf = select((float8)0.f, f.even, ok), vf = select((float8)0.f, f.odd, ok);
        const double8 x = FM_CVT_D8(xf);
        const double8 al = -T.x + x * T.z, n2 = al * al + be * be;
        const long8 use = FM_CVT_L8(ok) & (n2 >= 1e-12);
        const double8 u = FM_CVT_D8(uf) * cam.inv_fx - (ur0 + x * (urx - om.y * x));
        const double8 v = FM_CVT_D8(vf) * cam.inv_fy - (vr0 - x * (om.y * y + om.z));
        double8 w = use ? 1.0 / (use ? n2 : (double8)1.0) : (double8)0.0;
        if (weighted)
            w *= FM_CVT_D8(vload8(0, wrow + c0));
        const double8 pa = al * u + be * v, pe = be * u - al * v;
        cnt += use ? (double8)1.0 : (double8)0.0;
        along += w * pa * pa;
        across += w * pe * pe;
    }
    double c = FM_HSUMD8(cnt), ac = FM_HSUMD8(across), al_ = FM_HSUMD8(along);
    for (int col = wv; col < width; ++col) { /* the ragged end of the row */
        const float fu = frow[2 * col], fv = frow[2 * col + 1];
        const double x = xt[col], al = -T.x + x * T.z, n2 = al * al + be * be;
        if (!fm_flow_valid(fu, fv) || (has_mask && !mrow[col]) || n2 < 1e-12)
            continue;
        const double u = fu * cam.inv_fx - (ur0 + x * (urx - om.y * x));
        const double v = fv * cam.inv_fy - (vr0 - x * (om.y * y + om.z));
        const double pa = al * u + be * v, pe = be * u - al * v;
        const double wi = (weighted ? wrow[col] : 1.0) / n2;
        c += 1.0;
        al_ += wi * pa * pa;
        ac += wi * pe * pe;
    }
    __global double *out = partial + (size_t)get_global_id(0) * FM_NEV;
    out[0] = c; out[1] = ac; out[2] = al_;
}

/* [BH] section 3.4, eq. 55-60: the Lagrange-constraint solution at one
 * pixel (x0, y0) with flow (u0, v0) is T0 proportional to adj(G) n with
 * n = (u0, v0, -(x0 u0 + y0 v0)); the factor K of eq. 59 has the sign of
 * Delta_0 = -n^T adj(G) n <= 0 when Z0 > 0, so the per-point direction is
 * -adj(G) n / |adj(G) n|. The host averages these unit vectors over all
 * valid pixels, as the paper proposes. adj is passed packed and scaled to a
 * largest entry of 1. Output per row: count, sum of the unit vectors (3). */
#define FM_NLG 4

__kernel void fm_lagrange(__global const float2 *flow,
                          __global const uchar *mask, int has_mask,
                          int width, int height, fm_cam cam,
                          double8 adj,
                          __global double *partial)
{
    const int row = get_global_id(0);
    if (row >= height)
        return;
    const double y = fm_norm_y(row, cam);
    double c = 0.0, s0 = 0.0, s1 = 0.0, s2 = 0.0;
    __global const float2 *frow = flow + (size_t)row * width;
    __global const uchar *mrow = mask + (size_t)row * width;
    for (int col = 0; col < width; ++col) {
        const float2 f = frow[col];
        int ok = fm_flow_valid(f.x, f.y);
        if (has_mask)
            ok &= mrow[col] != 0;
        if (!ok)
            continue;
        const double x = fm_norm_x(col, cam);
        const double u = fm_norm_u(f.x, cam), v = fm_norm_v(f.y, cam);
        const double n0 = u, n1 = v, n2 = -(x * u + y * v);
        /* adj packed as 11 22 33 12 23 13 */
        const double a0 = adj.s0 * n0 + adj.s3 * n1 + adj.s5 * n2;
        const double a1 = adj.s3 * n0 + adj.s1 * n1 + adj.s4 * n2;
        const double a2 = adj.s5 * n0 + adj.s4 * n1 + adj.s2 * n2;
        const double len = sqrt(a0 * a0 + a1 * a1 + a2 * a2);
        if (!(len > 0.0))
            continue; /* zero flow: Delta_0 = 0, no solution at this point */
        c += 1.0;
        s0 -= a0 / len; s1 -= a1 / len; s2 -= a2 / len;
    }
    __global double *out = partial + (size_t)row * FM_NLG;
    out[0] = c; out[1] = s0; out[2] = s1; out[3] = s2;
}
