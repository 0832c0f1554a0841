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
/* One work-item per row (work-groups of one item, as kernels/moments.cl);
 * the mode is uniform, so each loop below is branch-free (selects) and
 * vectorises. */
__kernel void fm_residuals(__global const float *flow,
                           __global const uchar *mask, int has_mask,
                           int width, int height, fm_cam cam,
                           float4 T, float4 omega, int mode, __global const float *xt,
                           __global float *res)
{
    const int row = get_global_id(0);
    if (row >= height)
        return;
    const float y = fm_norm_y(row, cam);
    const float ifx = (float)cam.inv_fx, ify = (float)cam.inv_fy;
    const float nan = as_float(0x7fc00000u);
    __global const float *frow = flow + (size_t)row * width * 2;
    __global const uchar *mrow = mask + (size_t)row * width;
    __global float *rrow = res + (size_t)row * width;
    /* rotational flow, [BH] eq. 8: u_r = a x y - b (1 + x^2) + c y,
     * v_r = a (1 + y^2) - b x y - c x */
    const float be = -T.y + y * T.z;
    if (mode & FM_RES_FLOW) {
        for (int col = 0; col < width; ++col) {
            const float fu = frow[2 * col], fv = frow[2 * col + 1], x = xt[col];
            const int ok = fm_flow_valid(fu, fv) & (!has_mask || mrow[col] != 0);
            const float du = fu * ifx - (omega.x * x * y - omega.y * (x * x + 1.f) + omega.z * y);
            const float dv = fv * ify - (omega.x * (y * y + 1.f) - omega.y * x * y - omega.z * x);
            rrow[col] = ok ? sqrt(du * du + dv * dv) : nan;
        }
    } else if (mode & FM_RES_INVERSE_DEPTH) {
        for (int col = 0; col < width; ++col) {
            const float fu = frow[2 * col], fv = frow[2 * col + 1], x = xt[col];
            const int ok = fm_flow_valid(fu, fv) & (!has_mask || mrow[col] != 0);
            const float du = fu * ifx - (omega.x * x * y - omega.y * (x * x + 1.f) + omega.z * y);
            const float dv = fv * ify - (omega.x * (y * y + 1.f) - omega.y * x * y - omega.z * x);
            const float al = -T.x + x * T.z, n2 = al * al + be * be;
            rrow[col] = (ok && n2 >= 1e-12f) ? (al * du + be * dv) / n2 : nan;
        }
    } else {
        const int pos = (mode & FM_RES_DEPTH_POSITIVE) != 0;
        for (int col = 0; col < width; ++col) {
            const float fu = frow[2 * col], fv = frow[2 * col + 1], x = xt[col];
            int ok = fm_flow_valid(fu, fv) & (!has_mask || mrow[col] != 0);
            const float u = fu * ifx, v = fv * ify;
            const float du = u - (omega.x * x * y - omega.y * (x * x + 1.f) + omega.z * y);
            const float dv = v - (omega.x * (y * y + 1.f) - omega.y * x * y - omega.z * x);
            const float al = -T.x + x * T.z;
            const float n = sqrt(al * al + be * be);
            /* across A T: (al dv - be du) / |A T| = (T . q - (K T) . Omega) / |A T| */
            const float r = (al * dv - be * du) / n;
            if (pos)
                ok &= al * du + be * dv > 0.f;
            rrow[col] = (ok && n >= 1e-6f) ? r : nan;
        }
    }
}

/* loss: 1 Cauchy w = 1 / (1 + (r/(c s))^2); 2 Huber w = min(1, c s / |r|);
 * 3 Tukey w = (1 - (r/(c s))^2)^2 for |r| < c s, else 0; 4 (auto's inlier
 * set) w = 1 for |r| < c s, else 0. NaN -> 0. */
__kernel void fm_weights(__global const float *res, int n, int loss, float cs,
                         __global float *wts)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    const float r = res[i];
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
    wts[i] = w;
}
