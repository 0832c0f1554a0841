/* hs.cl - coarse-to-fine Horn & Schunck optical flow with warping.
 *
 * [HS] B. K. P. Horn and B. G. Schunck, "Determining Optical Flow",
 *      Artificial Intelligence 17, 1981 ([EB] reference 5): the flow (u, v)
 *      minimises  sum (Ix u + Iy v + It)^2 + alpha^2 (|grad u|^2 + |grad v|^2)
 *      (the brightness-constancy error plus alpha^2 times the departure from
 *      smoothness: [HS]'s brightness-change constraint, smoothness measure and
 *      their minimisation).
 * Made usable for motions of many pixels the usual way (e.g. Brox et al.,
 * ECCV 2004 [BBPW]; Sun, Roth & Black, "Secrets of Optical Flow Estimation",
 * CVPR 2010 [SRB]): a Gaussian pyramid, coarse to fine; at each level frame1
 * is warped by the current flow w and the brightness constraint is
 * linearised about w, so that the unknown is the total flow U = w + dU:
 *      Ix U + Iy V + It' = 0,   It' = I1(x + w) - I0(x) - Ix w_u - Iy w_v.
 *
 * Robust penalties ([SRB]'s "Classic-C"; Black & Anandan, CVIU 63, 1996):
 * either square of the energy may be replaced by the Charbonnier function
 *      rho(s^2) = 2 eps^2 (sqrt(1 + s^2 / eps^2) - 1)   (s^2 for |s| << eps, 2 eps |s| beyond),
 * with s the brightness residual (eps = data_eps, in units of the intensity
 * range) and s = |grad w| (eps = smooth_eps, pixels per pixel); eps = 0
 * keeps [HS]'s square. The minimiser is approached by lagged weights
 * (iteratively reweighted least squares, [BBPW] section 3): at the start of
 * each warp, from the current flow w,
 *      psi = rho'(r^2)  = 1 / sqrt(1 + r^2 / data_eps^2),  r = I1(x + w) - I0(x),
 *      g   = rho'(|grad w|^2) = 1 / sqrt(1 + |grad w|^2 / smooth_eps^2)  (per pixel),
 * and the edge between neighbours p and n weighs g_pn = h_p h_n, h = sqrt(g)
 * (the geometric mean of the two diffusivities; h = 1 for the square). The
 * discrete Euler-Lagrange equations, a = alpha^2, W = sum_n g_pn over the
 * in-image neighbours (a Neumann boundary; W = N, their number, for [HS]),
 * are per pixel
 *      [psi Ix^2 + a W, psi Ix Iy; psi Ix Iy, psi Iy^2 + a W] (U, V)
 *          = a (sum g_pn U_n, sum g_pn V_n) - psi It' (Ix, Iy),
 * whose exact pointwise solution given the neighbours is [HS]'s update with
 * the weighted neighbour mean (Ubar, Vbar) = (sum g_pn U_n, sum g_pn V_n) / W:
 *      (U, V) = (Ubar, Vbar) - psi (Ix, Iy) (Ix Ubar + Iy Vbar + It')
 *                                    / (psi (Ix^2 + Iy^2) + a W).
 * (psi enters by scaling Ix, Iy and It' by sqrt(psi).) [HS] iterate it
 * Jacobi-style; here it is applied by red-black successive over-relaxation
 * (pixels with (row + col) even, then odd, each relaxed by omega), which
 * converges an order of magnitude faster. After every warp the flow is
 * median filtered ([SRB]'s heuristic, which removes the outliers of the
 * linearisation). The host (flow_hs.c) sets a = alpha^2 f^(2 l) at level l
 * (f = alpha_level_factor, l = 0 the finest) and the warps per level.
 *
 * Layouts. Images are float32 row-major; the flow between kernels is float2
 * (u, v) interleaved, the library's layout. The SOR sweeps work on a split
 * ("red-black") layout instead, in which each colour of each quantity is a
 * plane of its own: pixel (row, col) has colour (row + col) & 1 and index
 * k = col >> 1 in its row of that colour's plane, stored at
 * (row + 1) * P + k + 1, with P = 8 * ceil(ceil(w / 2) / 8) + 2. The guard
 * row above and below, the guard column left and right and the padding past
 * the last pixel of a row are zero, so missing neighbours add nothing (their
 * h is 0) and every SOR work-item handles 8 consecutive pixels of one colour
 * with plain float8 loads (PoCL does not vectorise the strided red-black
 * access on its own). The planes, each (h + 2) * P floats: FM_HS_U, FM_HS_V
 * (the flow), and per pixel, scaled by s = (psi (Ix^2 + Iy^2) + a W)^-1/2,
 * FM_HS_GX = s sqrt(psi) Ix, FM_HS_GY = s sqrt(psi) Iy, FM_HS_C = s
 * sqrt(psi) It', then FM_HS_K = h_p / W and FM_HS_H = h_p; plane (quantity,
 * colour) starts at (2 quantity + colour) plane_size, FM_HS_PLANES in all.
 */
#define FM_HS_U 0
#define FM_HS_V 1
#define FM_HS_GX 2
#define FM_HS_GY 3
#define FM_HS_C 4
#define FM_HS_K 5
#define FM_HS_H 6
#define FM_HS_PLANES 14 /* 7 quantities x 2 colours; flow_hs.c sizes the buffer so */

/* Clamped (edge-replicating) read of an image. */
inline float fm_hs_px(__global const float *img, int w, int h, int x, int y)
{
    x = clamp(x, 0, w - 1);
    y = clamp(y, 0, h - 1);
    return img[(size_t)y * w + x];
}

/* Map intensities to [0, 1]: img = (img - lo) * scale, in place (in double,
 * so that no finite float range can overflow or underflow). */
__kernel void fm_hs_normalise(__global float *img, int n, double lo, double scale)
{
    const int i = get_global_id(0);
    if (i < n)
        img[i] = (float)(((double)img[i] - lo) * scale);
}

/* One pyramid step: Gaussian blur and decimation by 2. The coarse pixel
 * (col, row) is centred on the fine position (2 col + 0.5, 2 row + 0.5), so
 * it covers fine pixels 2 col and 2 col + 1; taps g[0..7] weigh the fine
 * offsets -3..4 from 2 col (the Gaussian sampled at offset - 0.5, normalised
 * on the host). Separable, with edge replication. */
__kernel void fm_hs_downsample(__global const float *src, int sw, int sh,
                               __global float *dst, int dw, int dh, float8 g)
{
    const int col = get_global_id(0), row = get_global_id(1);
    if (col >= dw || row >= dh)
        return;
    const float t[8] = {g.s0, g.s1, g.s2, g.s3, g.s4, g.s5, g.s6, g.s7};
    float acc = 0.0f;
    for (int r = 0; r < 8; ++r) {
        const int y = clamp(2 * row - 3 + r, 0, sh - 1);
        __global const float *line = src + (size_t)y * sw;
        float racc = 0.0f;
        for (int c = 0; c < 8; ++c)
            racc += t[c] * line[clamp(2 * col - 3 + c, 0, sw - 1)];
        acc += t[r] * racc;
    }
    dst[(size_t)row * dw + col] = acc;
}

/* Coarse flow (cw x ch) to the next finer level (w x h): bilinear at the
 * coarse position of the fine pixel centre, (col - 0.5)/2, values x 2. */
__kernel void fm_hs_upsample(__global const float2 *src, int cw, int ch,
                             __global float2 *dst, int w, int h)
{
    const int col = get_global_id(0), row = get_global_id(1);
    if (col >= w || row >= h)
        return;
    const float x = clamp(0.5f * (float)col - 0.25f, 0.0f, (float)(cw - 1));
    const float y = clamp(0.5f * (float)row - 0.25f, 0.0f, (float)(ch - 1));
    const int x0 = min((int)x, cw - 2), y0 = min((int)y, ch - 2);
    const float fx = x - (float)x0, fy = y - (float)y0;
    __global const float2 *p = src + (size_t)y0 * cw + x0;
    const float2 top = p[0] + fx * (p[1] - p[0]);
    const float2 bot = p[cw] + fx * (p[cw + 1] - p[cw]);
    dst[(size_t)row * w + col] = 2.0f * (top + fy * (bot - top));
}

/* 5-point central difference (-1, 8, 0, -8, 1)/12 of f sampled at offsets
 * -2..2 ([SRB]; [HS] use 2 x 2 x 2 first differences). */
#define FM_HS_D5(m2, m1, p1, p2) (((m2) - 8.0f * (m1) + 8.0f * (p1) - (p2)) * (1.0f / 12.0f))

/* The gradient (d/dx, d/dy) of an image, edge-replicated, once per level
 * and frame: the warps then interpolate it instead of differentiating the
 * interpolated image (the same thing away from the border, since bilinear
 * interpolation commutes with a stencil of integer offsets). */
__kernel void fm_hs_gradient(__global const float *img, int w, int h, __global float2 *grad)
{
    const int col = get_global_id(0), row = get_global_id(1);
    if (col >= w || row >= h)
        return;
    grad[(size_t)row * w + col] = (float2)(
        FM_HS_D5(fm_hs_px(img, w, h, col - 2, row), fm_hs_px(img, w, h, col - 1, row),
                 fm_hs_px(img, w, h, col + 1, row), fm_hs_px(img, w, h, col + 2, row)),
        FM_HS_D5(fm_hs_px(img, w, h, col, row - 2), fm_hs_px(img, w, h, col, row - 1),
                 fm_hs_px(img, w, h, col, row + 1), fm_hs_px(img, w, h, col, row + 2)));
}

/* The square root h = g^1/2 of the diffusivity g = 1 / sqrt(1 + |grad w|^2 /
 * eps^2) of the current flow (see the top), per pixel into hbuf; |grad w|^2 =
 * |du/dx|^2 + |du/dy|^2 + |dv/dx|^2 + |dv/dy|^2 by central differences
 * (one-sided at the border). eps = smooth_eps > 0 (the host skips the
 * kernel and fills hbuf with 1 for eps = 0). h >= 1e-3 keeps W > 0. */
__kernel void fm_hs_diffusivity(__global const float2 *flow, int w, int h, float inv_eps2,
                                __global float *hbuf)
{
    const int col = get_global_id(0), row = get_global_id(1);
    if (col >= w || row >= h)
        return;
    const int cl = max(col - 1, 0), cr = min(col + 1, w - 1);
    const int ru = max(row - 1, 0), rd = min(row + 1, h - 1);
    /* w, h >= 8, so cr > cl and rd > ru */
    const float2 dx = (flow[(size_t)row * w + cr] - flow[(size_t)row * w + cl]) / (float)(cr - cl);
    const float2 dy = (flow[(size_t)rd * w + col] - flow[(size_t)ru * w + col]) / (float)(rd - ru);
    const float q = dot(dx, dx) + dot(dy, dy);
    hbuf[(size_t)row * w + col] = max(rsqrt(sqrt(1.0f + q * inv_eps2)), 1e-3f);
}

/* Linearise the brightness constraint about the current flow (see the top)
 * and write the SOR coefficients and the flow of every pixel into the split
 * layout: Ix, Iy are the average of the gradient of I0 at x and of I1 at
 * x + w ([SRB]'s blend 0.5), It = I1(x + w) - I0(x), with I1 and its
 * gradient interpolated bilinearly; the data weight psi (0 < psi <= 1, 1
 * when inv_deps2 = 0) comes from r = It. Where x + w leaves the image the
 * constraint is dropped (Ix = Iy = It' = 0): the flow there is filled in by
 * the smoothness term alone. hbuf holds h per pixel (fm_hs_diffusivity). */
__kernel void fm_hs_derivatives(__global const float *I0, __global const float2 *G0,
                                __global const float *I1, __global const float2 *G1,
                                __global const float2 *flow, int w, int h, float a,
                                float inv_deps2, __global const float *hbuf,
                                __global float *split, int P, int plane_size)
{
    const int col = get_global_id(0), row = get_global_id(1);
    if (col >= w || row >= h)
        return;
    const size_t i = (size_t)row * w + col;
    const float2 f = flow[i];
    const float X = (float)col + f.x, Y = (float)row + f.y;
    const int inside = X >= 0.0f && X <= (float)(w - 1) && Y >= 0.0f && Y <= (float)(h - 1);
    /* bilinear interpolation at (X, Y) clamped to the image (w, h >= 2) */
    const float xc = clamp(X, 0.0f, (float)(w - 1)), yc = clamp(Y, 0.0f, (float)(h - 1));
    const int x0 = min((int)xc, w - 2), y0 = min((int)yc, h - 2);
    const float fx = xc - (float)x0, fy = yc - (float)y0;
    const size_t j = (size_t)y0 * w + x0;
    const float t1 = I1[j] + fx * (I1[j + 1] - I1[j]);
    const float b1 = I1[j + w] + fx * (I1[j + w + 1] - I1[j + w]);
    const float2 tg = G1[j] + fx * (G1[j + 1] - G1[j]);
    const float2 bg = G1[j + w] + fx * (G1[j + w + 1] - G1[j + w]);
    const float i1 = t1 + fy * (b1 - t1);
    const float2 g = 0.5f * (G0[i] + (tg + fy * (bg - tg)));
    const float r = i1 - I0[i];
    const float sp = rsqrt(sqrt(1.0f + r * r * inv_deps2)); /* sqrt(psi) */
    const float ix = inside ? sp * g.x : 0.0f, iy = inside ? sp * g.y : 0.0f;
    const float itp = inside ? sp * r - ix * f.x - iy * f.y : 0.0f;
    const float hp = hbuf[i];
    const float hn = (col > 0 ? hbuf[i - 1] : 0.0f) + (col < w - 1 ? hbuf[i + 1] : 0.0f) +
                     (row > 0 ? hbuf[i - w] : 0.0f) + (row < h - 1 ? hbuf[i + w] : 0.0f);
    const float wsum = hp * hn; /* W >= 2e-6 (h >= 1e-3, two neighbours at least) */
    const float sc = rsqrt(ix * ix + iy * iy + a * wsum); /* a W >= 2e-36: finite */
    const int colour = (row + col) & 1;
    const size_t at = (size_t)(row + 1) * P + (col >> 1) + 1;
    __global float *plane = split + (size_t)colour * plane_size + at;
    const size_t q = 2 * (size_t)plane_size; /* from one quantity to the next */
    plane[FM_HS_U * q] = f.x;
    plane[FM_HS_V * q] = f.y;
    plane[FM_HS_GX * q] = sc * ix;
    plane[FM_HS_GY * q] = sc * iy;
    plane[FM_HS_C * q] = sc * itp;
    plane[FM_HS_K * q] = hp / wsum;
    plane[FM_HS_H * q] = hp;
}

/* The SOR update of 8 consecutive pixels of `colour` (k = 8 j .. 8 j + 7 of
 * row `row`) in place, from their four neighbours, which all have the other
 * colour (so a half-sweep has no data race). In row r the left and right
 * neighbours of own-colour index k are other-colour indices k - 1 + o and
 * k + o, o = (r + colour) & 1; the neighbours above and below have index k
 * in rows r - 1 and r + 1. The update is the one at the top, in the scaled
 * coefficients:
 *      e = GX Ubar + GY Vbar + C,  (U, V) <- (U, V) + omega ((Ubar, Vbar) - e (GX, GY) - (U, V)).
 * Padding pixels have all coefficients 0 and stay 0. */
inline void fm_hs_sor8(__global float *split, int P, int plane_size, float omega, int colour,
                       int j, int row)
{
    const size_t q = 2 * (size_t)plane_size;
    __global float *own = split + (size_t)colour * plane_size;
    __global const float *other = split + (size_t)(1 - colour) * plane_size;
    const size_t at = (size_t)(row + 1) * P + 8 * (size_t)j + 1;
    const int o = (row + colour) & 1;
    __global const float *ou = other + FM_HS_U * q + at, *ov = other + FM_HS_V * q + at;
    __global const float *oh = other + FM_HS_H * q + at;
    const float8 hl = vload8(0, oh + o - 1), hr = vload8(0, oh + o), hu = vload8(0, oh - P),
                 hd = vload8(0, oh + P);
    const float8 su = hl * vload8(0, ou + o - 1) + hr * vload8(0, ou + o) +
                      hu * vload8(0, ou - P) + hd * vload8(0, ou + P);
    const float8 sv = hl * vload8(0, ov + o - 1) + hr * vload8(0, ov + o) +
                      hu * vload8(0, ov - P) + hd * vload8(0, ov + P);
    const float8 k = vload8(0, own + FM_HS_K * q + at);
    const float8 ub = su * k, vb = sv * k;
    const float8 gx = vload8(0, own + FM_HS_GX * q + at), gy = vload8(0, own + FM_HS_GY * q + at);
    const float8 e = gx * ub + gy * vb + vload8(0, own + FM_HS_C * q + at);
    __global float *pu = own + FM_HS_U * q + at, *pv = own + FM_HS_V * q + at;
    const float8 u = vload8(0, pu), v = vload8(0, pv);
    vstore8(u + omega * ((ub - e * gx) - u), 0, pu);
    vstore8(v + omega * ((vb - e * gy) - v), 0, pv);
}

/* One half-sweep of red-black SOR over the pixels of `colour`; global size
 * >= (P - 2) / 8 x h. */
__kernel void fm_hs_sor(__global float *split, int P, int plane_size, int h, float omega,
                        int colour)
{
    const int j = get_global_id(0), row = get_global_id(1);
    if (8 * j < P - 2 && row < h)
        fm_hs_sor8(split, P, plane_size, omega, colour, j, row);
}

/* All `iterations` sweeps (red then black) in one work-group, with a
 * barrier between half-sweeps: for the small pyramid levels, where the
 * launches of fm_hs_sor would cost more than the arithmetic. Launched as a
 * single work-group (global size = local size). */
__kernel void fm_hs_sor_fused(__global float *split, int P, int plane_size, int h,
                              float omega, int iterations)
{
    const int lid = get_local_id(0), nl = get_local_size(0);
    const int J = (P - 2) / 8, n = J * h;
    for (int it = 0; it < 2 * iterations; ++it) {
        for (int t = lid; t < n; t += nl) {
            const int row = t / J;
            fm_hs_sor8(split, P, plane_size, omega, it & 1, t - row * J, row);
        }
        barrier(CLK_GLOBAL_MEM_FENCE);
    }
}

/* The flow back from the split layout to float2 (u, v) per pixel. */
__kernel void fm_hs_merge(__global const float *split, int P, int plane_size,
                          __global float2 *flow, int w, int h)
{
    const int col = get_global_id(0), row = get_global_id(1);
    if (col >= w || row >= h)
        return;
    const size_t at = (size_t)((row + col) & 1) * plane_size + (size_t)(row + 1) * P + (col >> 1) + 1;
    const size_t q = 2 * (size_t)plane_size;
    flow[(size_t)row * w + col] = (float2)(split[FM_HS_U * q + at], split[FM_HS_V * q + at]);
}

/* The median of N = 2 m + 1 values v[0..N-1] (N = 9 or 25), lane by lane,
 * by forgetful selection: of the first m + 2 values, the smallest and the
 * largest cannot be the median of all N (each has m + 1 values on its other
 * side), so both are dropped and the next value joins; repeated until the
 * median of the last 3 is left. Min/max only (for 25 values, 165
 * compare-exchanges and a median of 3). The function is stamped out per N so
 * that every loop bound is a literal and the loops unroll into straight-line
 * code on registers; 16 lanes, i.e. 16 pixels at once (one AVX-512 register,
 * two AVX2 ones). v is overwritten; the median goes to *med.
 * No float16 crosses a call (common.cl): results through pointers, min and
 * max as the ternary operator (y < x ? y : x is OpenCL's min(x, y) for
 * non-NaN values; Horn-Schunck flow is finite). */
#define FM_MIN16(x, y) ((y) < (x) ? (y) : (x))
#define FM_MAX16(x, y) ((x) < (y) ? (y) : (x))
#define FM_HS_DEFINE_MEDIAN(N)                                                     \
    inline void fm_hs_median_##N(float16 *v, float16 *med)                          \
    {                                                                               \
        const int top = (N - 1) / 2 + 1; /* the buffer is v[r..top] */             \
        _Pragma("unroll") for (int r = 0; r < N - top - 1; ++r) {                   \
            _Pragma("unroll") for (int j = 1; j <= top; ++j) if (j > r) {           \
                const float16 x = v[r], y = v[j]; /* the minimum to v[r] */         \
                v[r] = FM_MIN16(x, y);                                              \
                v[j] = FM_MAX16(x, y);                                              \
            }                                                                       \
            _Pragma("unroll") for (int j = 1; j < top; ++j) if (j > r) {            \
                const float16 x = v[j], y = v[top]; /* the maximum to v[top] */     \
                v[j] = FM_MIN16(x, y);                                              \
                v[top] = FM_MAX16(x, y);                                            \
            }                                                                       \
            v[top] = v[top + 1 + r]; /* drop v[r] and v[top]; the next joins */     \
        }                                                                           \
        const int r = N - top - 1; /* the median of v[r], v[r + 1], v[top] */      \
        const float16 lo = FM_MIN16(v[r], v[r + 1]), hi = FM_MAX16(v[r], v[r + 1]); \
        *med = FM_MAX16(lo, FM_MIN16(hi, v[r + 2]));                                \
    }
FM_HS_DEFINE_MEDIAN(9)
FM_HS_DEFINE_MEDIAN(25)

/* Component `comp` (0 = u, 1 = v) of the flow at row y, columns c .. c + 15,
 * clamped to the image unless `fast` (all sixteen inside), to *out. */
inline void fm_hs_row16(__global const float *flow, int w, int y, int c, int comp, int fast,
                        float16 *out)
{
    __global const float *line = flow + 2 * (size_t)y * w;
    if (fast) {
        const float16 a = FM_VLOAD16(line + 2 * c), b = FM_VLOAD16(line + 2 * c + 16);
        *out = comp ? (float16)(a.odd, b.odd) : (float16)(a.even, b.even);
        return;
    }
    float t[16];
    for (int l = 0; l < 16; ++l)
        t[l] = line[2 * clamp(c + l, 0, w - 1) + comp];
    *out = FM_VLOAD16(t);
}

/* The S x S median (S = 3 or 5) of one flow component at columns c .. c + 15
 * of `row`, edge-replicated, to *med. */
#define FM_HS_DEFINE_MEDIAN_COMP(S, N)                                                  \
    inline void fm_hs_median_comp##S(__global const float *flow, int w, int h, int row,  \
                                     int c, int comp, int fast, float16 *med)             \
    {                                                                                    \
        float16 v[N];                                                                    \
        _Pragma("unroll") for (int dy = 0; dy < S; ++dy) {                               \
            const int y = clamp(row + dy - S / 2, 0, h - 1);                             \
            _Pragma("unroll") for (int dx = 0; dx < S; ++dx)                             \
                fm_hs_row16(flow, w, y, c + dx - S / 2, comp, fast, &v[S * dy + dx]);    \
        }                                                                                \
        fm_hs_median_##N(v, med);                                                        \
    }
FM_HS_DEFINE_MEDIAN_COMP(3, 9)
FM_HS_DEFINE_MEDIAN_COMP(5, 25)

/* size x size (3 or 5) median of u and of v separately, edge-replicated
 * ([SRB]); 16 consecutive pixels of a row per work-item, global size
 * >= ceil(w / 16) x h. */
__kernel void fm_hs_median(__global const float2 *src, __global float2 *dst, int w, int h,
                           int size)
{
    const int c = 16 * (int)get_global_id(0), row = get_global_id(1);
    if (c >= w || row >= h)
        return;
    __global const float *f = (__global const float *)src;
    const int r = size / 2;
    const int fast = c >= r && c + 15 + r <= w - 1;
    float16 mu, mv;
    if (size == 3) {
        fm_hs_median_comp3(f, w, h, row, c, 0, fast, &mu);
        fm_hs_median_comp3(f, w, h, row, c, 1, fast, &mv);
    } else {
        fm_hs_median_comp5(f, w, h, row, c, 0, fast, &mu);
        fm_hs_median_comp5(f, w, h, row, c, 1, fast, &mv);
    }
    __global float *out = (__global float *)(dst + (size_t)row * w + c);
    if (c + 15 < w) { /* interleave back to (u, v) pairs, 8 floats per store */
        const uint8 lo = (uint8)(0, 8, 1, 9, 2, 10, 3, 11), hi = lo + 4u;
        vstore8(shuffle2(mu.lo, mv.lo, lo), 0, out);
        vstore8(shuffle2(mu.lo, mv.lo, hi), 0, out + 8);
        vstore8(shuffle2(mu.hi, mv.hi, lo), 0, out + 16);
        vstore8(shuffle2(mu.hi, mv.hi, hi), 0, out + 24);
        return;
    }
    float us[16], vs[16];
    FM_VSTORE16(mu, us);
    FM_VSTORE16(mv, vs);
    for (int l = 0; l < w - c; ++l) {
        out[2 * l] = us[l];
        out[2 * l + 1] = vs[l];
    }
}
