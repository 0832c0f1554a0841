/* constraints.cl - the Jepson-Heeger linear subspace constraints.
 *
 * [EB] eq. 2-5: at centres i on a grid of spacing S, tau_i = sum_j c_j q_j
 * over the k x k patch around i, with the twisted flow q_j = u_j x s_j
 * (eq. 3, s = (x, y, 1) in normalised units) and coefficients c that are
 * orthogonal to every quadratic in the patch (so the rotational part of q,
 * |s|^2 Omega - (s . Omega) s, cancels and tau . T = 0 for noise-free flow),
 * with unit sum of squares. D = sum tau tau^T is reduced here; a patch with
 * any invalid pixel gives no constraint.
 *
 * Dithering ([EB] section 2.3): when sigma_d > 0, each tau_i gets
 * n_i * s_i / |s_i| added, n_i ~ N(0, sigma_d^2), drawn from a counter-based
 * hash of (seed, centre index) so the result is reproducible and
 * independent of the work split.
 *
 * Output per row of centres (FM_NCON doubles): count, D (6, packed 11 22 33
 * 12 23 13), then sum x_i, y_i, x_i^2, y_i^2, x_i y_i over the valid
 * centres (for the noise covariances of eq. 7 assembled on the host).
 * With write_tau != 0 each centre's (dithered) tau_i also goes to
 * taus[cyi * ncx + cxi] as (tau, 1), or (0, 0, 0, 0) where its patch has an
 * invalid pixel: the per-constraint vectors of the covariance and of the
 * robust reweighting (libflowmotion/src/subspace.c).
 */
#define FM_NCON 12

inline uint fm_hash(uint x)
{
    x ^= x >> 16; x *= 0x7feb352du;
    x ^= x >> 15; x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

/* two independent standard normals from (seed, index), Box-Muller */
inline float2 fm_gauss2(uint seed_lo, uint seed_hi, uint index)
{
    const uint h1 = fm_hash(index ^ fm_hash(seed_lo ^ fm_hash(seed_hi)));
    const uint h2 = fm_hash(h1 ^ 0x9e3779b9u);
    const float u1 = ((float)(h1 >> 8) + 0.5f) * (1.0f / 16777216.0f);
    const float u2 = (float)(h2 >> 8) * (1.0f / 16777216.0f);
    const float r = sqrt(-2.0f * log(u1));
    return (float2)(r * cos(6.2831853f * u2), r * sin(6.2831853f * u2));
}

/* Add one constraint (already in normalised units) and its centre to acc. */
inline void fm_add_constraint(double *acc, double a0, double a1, double a2, double xc, double yc,
                              float sigma_d, uint seed_lo, uint seed_hi, uint index,
                              __global float4 *taus, int write_tau)
{
    if (sigma_d > 0.f) {
        const float n = sigma_d * fm_gauss2(seed_lo, seed_hi, index).x;
        const double is = 1.0 / sqrt(xc * xc + yc * yc + 1.0);
        a0 += n * xc * is;
        a1 += n * yc * is;
        a2 += n * is;
    }
    if (write_tau)
        taus[index] = (float4)((float)a0, (float)a1, (float)a2, 1.f);
    acc[0] += 1.0;
    acc[1] += a0 * a0; acc[2] += a1 * a1; acc[3] += a2 * a2;
    acc[4] += a0 * a1; acc[5] += a1 * a2; acc[6] += a0 * a2;
    acc[7] += xc; acc[8] += yc; acc[9] += xc * xc; acc[10] += yc * yc;
    acc[11] += xc * yc;
}

/* What both constraint kernels take, start and end with (one work-item per
 * row cyi of centres; row_c the image row of its centres, r the patch
 * radius, kp the padded row length of coef, acc the row's FM_NCON sums). */
#define FM_CONSTRAINT_PARAMS                                                               \
    __global const float *flow, __global const uchar *mask, int has_mask, int width,       \
        int height, fm_cam cam, __constant float *coef, int k, int spacing, int ncx,        \
        int ncy, int x0, int y0, float sigma_d, uint seed_lo, uint seed_hi,                 \
        __global const float *xt, __global const float *xs, __global const float *yt,       \
        __global const float *ys, __global double *partial, __global float4 *taus,          \
        int write_tau
#define FM_CONSTRAINT_PROLOGUE(row_spacing)                                                \
    const int cyi = get_global_id(0);                                                      \
    if (cyi >= ncy)                                                                        \
        return;                                                                            \
    const int r = k / 2, kp = (k + 7) & ~7;                                                \
    const int row_c = y0 + cyi * (row_spacing);                                            \
    double acc[FM_NCON];                                                                   \
    for (int i = 0; i < FM_NCON; ++i)                                                      \
        acc[i] = 0.0;                                                                      \
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7)

inline void fm_store_constraint_sums(__global double *partial, int cyi, const double *acc)
{
    __global double *out = partial + (size_t)cyi * FM_NCON;
    for (int i = 0; i < FM_NCON; ++i)
        out[i] = acc[i];
}

/* The flow stays in pixels inside the patch sums: with the coordinate
 * tables xs = x/fy (per column) and ys = y/fx (per row) of moments.cl,
 *   tau = (sum c v / fy, -sum c u / fx, sum c (u ys - v xs)).
 * coef is stored k rows of kp = k rounded up to 8 (zero padded).
 *
 * Sparse grids (S > 1): one work-item per row of centres, each patch row
 * read 8 pixels at a time (lanes along the patch row). */
__kernel void fm_constraints(FM_CONSTRAINT_PARAMS)
{
    FM_CONSTRAINT_PROLOGUE(spacing);
    for (int cxi = 0; cxi < ncx; ++cxi) {
        const int col_c = x0 + cxi * spacing, c0 = col_c - r;
        float8 t0 = 0.f, t1 = 0.f, t2 = 0.f;
        int bad = 0;
        for (int dy = 0; dy < k; ++dy) {
            const int row = row_c - r + dy;
            const float ysr = ys[row];
            __global const float *frow = flow + (size_t)row * width * 2;
            for (int j = 0; j < kp; j += 8) {
                const int col = c0 + j;
                const float8 c = vload8(0, coef + dy * kp + j);
                const int8 in = lane < (k - j);
                float16 f;
                float8 xsv;
                int8 ok;
                FM_LOAD8(frow, mask + (size_t)row * width, has_mask, xs, col, width, k - j, f, xsv,
                         ok);
                bad |= any(in & ~ok);
                const float8 u = select((float8)0.f, f.even, ok & in);
                const float8 v = select((float8)0.f, f.odd, ok & in);
                t0 += c * v;
                t1 -= c * u;
                t2 += c * (u * ysr - v * xsv);
            }
        }
        if (bad) {
            if (write_tau)
                taus[cyi * ncx + cxi] = (float4)0.f;
            continue;
        }
        fm_add_constraint(acc, FM_HSUM8(t0) * cam.inv_fy, FM_HSUM8(t1) * cam.inv_fx,
                          FM_HSUM8(t2), xt[col_c], yt[row_c], sigma_d, seed_lo, seed_hi,
                          (uint)(cyi * ncx + cxi), taus, write_tau);
    }
    fm_store_constraint_sums(partial, cyi, acc);
}

/* Dense grids (S = 1): one work-item per row of centres, eight adjacent
 * centres per step (lanes across centres), every tap a float16 load. */
__kernel void fm_constraints_dense(FM_CONSTRAINT_PARAMS)
{
    FM_CONSTRAINT_PROLOGUE(1);
    for (int cxi = 0; cxi < ncx; cxi += 8) {
        const int col_c = x0 + cxi;          /* centre of lane 0 */
        const int8 live = lane < (ncx - cxi); /* lanes with a centre */
        float8 t0 = 0.f, t1 = 0.f, t2 = 0.f;
        int8 bad = 0;
        for (int dy = 0; dy < k; ++dy) {
            const int row = row_c - r + dy;
            const float ysr = ys[row];
            __global const float *frow = flow + (size_t)row * width * 2;
            for (int dx = 0; dx < k; ++dx) {
                const int col = col_c - r + dx; /* pixel of lane 0 */
                const float c = coef[dy * kp + dx];
                float16 f;
                float8 xsv;
                int8 ok;
                FM_LOAD8(frow, mask + (size_t)row * width, has_mask, xs, col, width, 8, f, xsv,
                         ok);
                bad |= ~ok;
                const float8 u = select((float8)0.f, f.even, ok);
                const float8 v = select((float8)0.f, f.odd, ok);
                t0 += c * v;
                t1 -= c * u;
                t2 += c * (u * ysr - v * xsv);
            }
        }
        const int8 use = live & ~bad;
        float ta0[8], ta1[8], ta2[8];
        int ua[8];
        vstore8(t0, 0, ta0);
        vstore8(t1, 0, ta1);
        vstore8(t2, 0, ta2);
        vstore8(use, 0, ua);
        for (int l = 0; l < 8; ++l) {
            if (ua[l])
                fm_add_constraint(acc, ta0[l] * cam.inv_fy, ta1[l] * cam.inv_fx, ta2[l],
                                  xt[col_c + l], yt[row_c], sigma_d, seed_lo, seed_hi,
                                  (uint)(cyi * ncx + cxi + l), taus, write_tau);
            else if (write_tau && cxi + l < ncx)
                taus[cyi * ncx + cxi + l] = (float4)0.f;
        }
    }
    fm_store_constraint_sums(partial, cyi, acc);
}
