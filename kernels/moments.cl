/* moments.cl - one pass over the flow field reducing it to the fixed sums
 * from which every Bruss & Horn estimator is solved on the host.
 *
 * Per valid pixel, with normalised x, y and flow u_n = u/fx, v_n = v/fy:
 *   q = (v_n, -u_n, u_n*y - v_n*x)     twisted flow ([EB] eq. 3, s = (x, y, 1));
 *   G += q q^T                         the six moments a..f of [BH] eq. 38;
 *   geom += x^i y^j, i + j <= 4        the geometric sums of M ([BH] eq. 67)
 *                                      and of the general-motion objective;
 *   flow_u += u x^i y^j, flow_v += v x^i y^j, i + j <= 3
 *                                      n of [BH] eq. 68 and the linear terms of
 *                                      [BH] eq. 74 for any T.
 *
 * Speed: one work-item reduces one row (work-groups of one item: PoCL then
 * runs the loop as written, and larger groups spilled the accumulators). The
 * row is read as float16 (8 interleaved pixels) and every accumulator is a
 * float8, so the loop is SIMD without -cl-fast-relaxed-math. The flow stays
 * in pixels: the host applies the exact 1/fx, 1/fy factors to the finished
 * sums, and the coordinate tables xt (x), xs (x/fy) per column and yt (y),
 * ys (y/fx) per row are rounded once from double on the host, so that
 * q3 = u_n*y - v_n*x = u*ys - v*xs carries no systematic scale error.
 * The rotational-flow and geometric sums are only needed by some methods:
 * FM_MOM_FULL selects them; the translation-only kernel skips them.
 *
 * Accuracy: within a row, float32 sums run over blocks of FM_BLOCK pixels
 * (each SIMD lane adds FM_BLOCK/8 terms) and each block is folded into
 * double accumulators, so a block's rounding error is bounded and does not
 * grow with the image; the host adds the rows in double.
 *
 * Output: partial[item * FM_NMOM + k] (see the kernels for what an item
 * covers), in the order of fm_moments before
 * scaling: count, G[6] (as sum v^2, u^2, q3^2, u v, u q3, v q3), geom[1..14],
 * flow_u[10], flow_v[10] = 41 doubles (the translation-only kernel leaves
 * the sums it does not need at zero).
 */
#define FM_NMOM 41
#ifndef FM_BLOCK
#define FM_BLOCK 256
#endif


/* Add the sums of columns [cb, ce) of one row to acc[FM_NMOM]. */
inline void fm_moments_row(__global const float *flow, __global const uchar *mask, int has_mask,
                           int width, int row, __global const float *xt,
                           __global const float *xs, float y, float ys, const int full,
                           __global const float *wts, const int weighted, int cb, int ce,
                           double *acc)
{
    const float y2 = y * y;
    __global const float *frow = flow + (size_t)row * width * 2;
    __global const uchar *mrow = mask + (size_t)row * width;
    __global const float *wrow = wts + (size_t)row * width;
    const double dy = y, dy2 = y2, dy3 = y2 * y, dy4 = (double)y2 * y2;
    /* columns [cb, ce): the vector part up to wv, the rest one by one */
    const int wv = cb + ((ce - cb) & ~7);
    for (int c0 = cb; c0 < ce; c0 += FM_BLOCK) {
        const int c1 = min(c0 + FM_BLOCK, wv);
        float8 n = 0.f, g0 = 0.f, g1 = 0.f, g2 = 0.f, g3 = 0.f, g4 = 0.f, g5 = 0.f;
        float8 sx1 = 0.f, sx2 = 0.f, sx3 = 0.f, sx4 = 0.f;
        float8 su0 = 0.f, su1 = 0.f, su2 = 0.f, su3 = 0.f;
        float8 sv0 = 0.f, sv1 = 0.f, sv2 = 0.f, sv3 = 0.f;
        for (int col = c0; col < c1; col += 8) {
            const float16 f = FM_VLOAD16(frow + 2 * col);
            int8 ok = fm_valid8(f.even, f.odd);
            if (has_mask)
                ok &= (convert_int8(vload8(0, mrow + col)) != 0);
            /* weighted: every sum carries the pixel's weight a (robust IRLS);
             * otherwise a is 0 or 1 and u, v are already zero where it is 0 */
            const float8 w = select((float8)0.f,
                                    weighted ? vload8(0, wrow + col) : (float8)1.f, ok);
            const float8 u = select((float8)0.f, f.even, ok);
            const float8 v = select((float8)0.f, f.odd, ok);
            const float8 q = u * ys - v * vload8(0, xs + col);
            const float8 uw = weighted ? u * w : u, vw = weighted ? v * w : v;
            n += w;
            g0 += v * vw; g1 += u * uw; g2 += q * (weighted ? q * w : q);
            g3 += u * vw; g4 += uw * q; g5 += vw * q;
            su0 += uw; sv0 += vw;
            if (full) {
                const float8 x = vload8(0, xt + col);
                const float8 wx = w * x, wx2 = wx * x, wx3 = wx2 * x;
                sx1 += wx; sx2 += wx2; sx3 += wx3; sx4 += wx3 * x;
                const float8 ux = uw * x, ux2 = ux * x;
                su1 += ux; su2 += ux2; su3 += ux2 * x;
                const float8 vx = vw * x, vx2 = vx * x;
                sv1 += vx; sv2 += vx2; sv3 += vx2 * x;
            } else {
                su1 += uw * vload8(0, xt + col); /* sum u x, for the depth sign */
            }
        }
        /* the ragged end of the row (width not a multiple of 8), lane 0,
         * in the row's last block */
        if (c0 + FM_BLOCK >= ce && wv < ce) {
            for (int col = wv; col < ce; ++col) {
                const float uu = frow[2 * col], vv = frow[2 * col + 1];
                int ok = fm_flow_valid(uu, vv);
                if (has_mask)
                    ok &= mrow[col] != 0;
                const float w = ok ? (weighted ? wrow[col] : 1.f) : 0.f;
                const float u = ok ? uu : 0.f, v = ok ? vv : 0.f;
                const float uw = u * w, vw = v * w;
                const float x = xt[col], q = u * ys - v * xs[col];
                n.s0 += w;
                g0.s0 += v * vw; g1.s0 += u * uw; g2.s0 += q * q * w;
                g3.s0 += u * vw; g4.s0 += uw * q; g5.s0 += vw * q;
                su0.s0 += uw; sv0.s0 += vw; su1.s0 += uw * x;
                if (full) {
                    const float wx = w * x, wx2 = wx * x, wx3 = wx2 * x;
                    sx1.s0 += wx; sx2.s0 += wx2; sx3.s0 += wx3; sx4.s0 += wx3 * x;
                    const float ux2 = uw * x * x, vx = vw * x, vx2 = vx * x;
                    su2.s0 += ux2; su3.s0 += ux2 * x;
                    sv1.s0 += vx; sv2.s0 += vx2; sv3.s0 += vx2 * x;
                }
            }
        }
        /* fold: the monomial x^i y^j on this row is (sum x^i) * y^j */
        const double dn = FM_HSUM8(n);
        acc[0] += dn;
        acc[1] += FM_HSUM8(g0); acc[2] += FM_HSUM8(g1); acc[3] += FM_HSUM8(g2);
        acc[4] += FM_HSUM8(g3); acc[5] += FM_HSUM8(g4); acc[6] += FM_HSUM8(g5);
        const double u0 = FM_HSUM8(su0), u1 = FM_HSUM8(su1), v0 = FM_HSUM8(sv0);
        acc[21] += u0; acc[22] += u1; acc[23] += u0 * dy;
        acc[31] += v0; acc[33] += v0 * dy;
        if (full) {
            const double d1 = FM_HSUM8(sx1), d2 = FM_HSUM8(sx2), d3 = FM_HSUM8(sx3),
                         d4 = FM_HSUM8(sx4);
            /* geom[1..14]: x, y, x2, xy, y2, x3, x2y, xy2, y3, x4, x3y, x2y2, xy3, y4 */
            acc[7] += d1;        acc[8] += dn * dy;
            acc[9] += d2;        acc[10] += d1 * dy;  acc[11] += dn * dy2;
            acc[12] += d3;       acc[13] += d2 * dy;  acc[14] += d1 * dy2; acc[15] += dn * dy3;
            acc[16] += d4;       acc[17] += d3 * dy;  acc[18] += d2 * dy2;
            acc[19] += d1 * dy3; acc[20] += dn * dy4;
            /* flow_u, flow_v: 1, x, y, x2, xy, y2, x3, x2y, xy2, y3 */
            const double u2 = FM_HSUM8(su2), u3 = FM_HSUM8(su3);
            acc[24] += u2; acc[25] += u1 * dy; acc[26] += u0 * dy2;
            acc[27] += u3; acc[28] += u2 * dy; acc[29] += u1 * dy2; acc[30] += u0 * dy3;
            const double v1 = FM_HSUM8(sv1), v2 = FM_HSUM8(sv2), v3 = FM_HSUM8(sv3);
            acc[32] += v1;
            acc[34] += v2; acc[35] += v1 * dy; acc[36] += v0 * dy2;
            acc[37] += v3; acc[38] += v2 * dy; acc[39] += v1 * dy2; acc[40] += v0 * dy3;
        }
    }
}

/* The batch kernels: fm_moments, every sum (the rotation, general-motion and
 * subspace methods), and fm_moments_t, the count, G and the four flow sums of
 * the depth sign only (the translation-only methods, [BH] 3.3, 3.4). One
 * body, written once as a macro so that each kernel is compiled with its
 * FULL constant (the translation-only loop then carries no dead sums).
 * Dimension 1 of the range is the field of a batch: field f starts at
 * flow + f * field_stride floats (mask + f * mask_stride bytes) and writes
 * items f * nitems ... of partial (nitems = the global size of dimension
 * 0). Each work-item reduces rows_per_item consecutive rows into one set
 * of sums, so that narrow fields drown neither in per-work-group overhead
 * (about a microsecond each in PoCL) nor in partial sums to read back. */
#define FM_MOMENTS_KERNEL(NAME, FULL)                                                         \
    __kernel void NAME(__global const float *flow, __global const uchar *mask, int has_mask,  \
                       int width, int height, __global const float *xt,                       \
                       __global const float *xs, __global const float *yt,                    \
                       __global const float *ys, __global double *partial,                    \
                       long field_stride, long mask_stride, int rows_per_item)                \
    {                                                                                         \
        const size_t f = get_global_id(1), item = get_global_id(0);                           \
        double acc[FM_NMOM];                                                                  \
        for (int k = 0; k < FM_NMOM; ++k)                                                     \
            acc[k] = 0.0;                                                                     \
        for (int row = item * rows_per_item, end = min(row + rows_per_item, height);          \
             row < end; ++row)                                                                \
            fm_moments_row(flow + f * field_stride, mask + f * mask_stride, has_mask, width,  \
                           row, xt, xs, yt[row], ys[row], (FULL), xt, 0, 0, width, acc);      \
        __global double *out = partial + (f * get_global_size(0) + item) * FM_NMOM;           \
        for (int k = 0; k < FM_NMOM; ++k)                                                     \
            out[k] = acc[k];                                                                  \
    }

FM_MOMENTS_KERNEL(fm_moments, 1)
FM_MOMENTS_KERNEL(fm_moments_t, 0)

/* Robust estimation: every sum, over column tiles of tile_w columns
 * (dimension 1 of the range is the tile), each pixel weighted by wts when
 * weighted != 0. Writes partial[(row * ntiles + tile) * FM_NMOM]. */
__kernel void fm_moments_w(__global const float *flow, __global const uchar *mask, int has_mask,
                           int width, int height, __global const float *xt,
                           __global const float *xs, __global const float *yt,
                           __global const float *ys, __global double *partial,
                           __global const float *wts, int weighted, int tile_w)
{
    const int row = get_global_id(0), tile = get_global_id(1), ntiles = get_global_size(1);
    if (row >= height)
        return;
    const int cb = min(tile * tile_w, width), ce = min(cb + tile_w, width);
    double acc[FM_NMOM];
    for (int k = 0; k < FM_NMOM; ++k)
        acc[k] = 0.0;
    if (weighted)
        fm_moments_row(flow, mask, has_mask, width, row, xt, xs, yt[row], ys[row], 1, wts, 1,
                       cb, ce, acc);
    else
        fm_moments_row(flow, mask, has_mask, width, row, xt, xs, yt[row], ys[row], 1, wts, 0,
                       cb, ce, acc);
    __global double *out = partial + ((size_t)row * ntiles + tile) * FM_NMOM;
    for (int k = 0; k < FM_NMOM; ++k)
        out[k] = acc[k];
}
