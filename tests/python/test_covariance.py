"""The covariance of every estimate (issue 11 item 2) against an independent
float64 numpy reference.

The reference writes the residuals and Jacobians of each objective again
(ML_2 [BH] eq. 17 / [EB] eq. 14, ML_ab [BH] eq. 72-74, translation-only
[BH] eq. 37, rotation [BH] eq. 63, and the constraint-level perturbation of
the subspace estimators, [EB] section 3), checks them by finite
differences, and forms cov = kappa n / (n - p) H^-1 S H^-1 and kappa from
the residuals' lag correlations. The library computes the pixel-level sums
in double from the same float32 flow and coordinates, so they agree to
rounding (1e-9 relative asked, far above double rounding of sums of ~1e4
terms); the constraint vectors are float32 sums in the library (see
test_subspace_covariance_matches_reference)."""
import math

import numpy as np
import pytest

import flowmotion
import reference as ref
from test_constraints import mask_coefficients

LAGS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
PARAMS = {"ml2": 5, "ml2-t": 2, "mlab": 5, "mlab-t": 2, "rotation": 3, "omega": 3}


# ---- the reference -----------------------------------------------------------
def coords(w, h, cam):
    """x, y as the kernels see them: rounded once to float32 from double."""
    x = np.float32((np.arange(w) - cam.cx) / cam.fx).astype(np.float64)
    y = np.float32((np.arange(h) - cam.cy) * (1.0 / cam.fy)).astype(np.float64)
    return np.meshgrid(x, y)


def tangent(T):
    T = np.asarray(T, float)
    a = np.eye(3)[int(np.argmin(np.abs(T)))]
    e1 = np.cross(T, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(T, e1)


def valid(flow, mask=None):
    f = flow.astype(np.float64)
    ok = np.all(np.isfinite(f), -1) & np.all(np.abs(f) <= 1e9, -1)
    if mask is not None:
        ok &= np.asarray(mask) != 0
    return ok


def pixel_terms(flow, cam, mask=None):
    """x, y, the valid pixels, the normalised flow u, v (0 where invalid)
    and the rows Bu, Bv of the rotational flow matrix B ([BH] eq. 8)."""
    h, w = flow.shape[:2]
    x, y = coords(w, h, cam)
    ok = valid(flow, mask)
    f = np.where(ok[..., None], flow.astype(np.float64), 0.0)
    u, v = f[..., 0] * (1.0 / cam.fx), f[..., 1] * (1.0 / cam.fy)
    Bu = np.stack([x * y, -(1 + x * x), y + 0 * x], -1)
    Bv = np.stack([1 + y * y, -x * y, -x], -1)
    return x, y, ok, u, v, Bu, Bv


def residuals(flow, cam, T, omega, obj, mask=None):
    """Per-pixel residual e(T, Omega) of objective obj (rotation: (H, W, 2))."""
    x, y, ok, u, v, Bu, Bv = pixel_terms(flow, cam, mask)
    om = np.zeros(3) if obj in ("ml2-t", "mlab-t") else np.asarray(omega, float)
    rx, ry = u - Bu @ om, v - Bv @ om
    if obj == "rotation":
        return np.stack([rx, ry], -1), ok
    T = np.asarray(T, float)
    ax, ay = -T[0] + x * T[2], -T[1] + y * T[2]
    c = ax * ry - ay * rx
    n2 = ax * ax + ay * ay
    # not within 2 px of the focus of expansion (no information on T there)
    ok &= n2 >= max(4 * T[2] ** 2 / (cam.fx * cam.fy), 1e-12)
    return (c / np.sqrt(n2) if obj.startswith("ml2") or obj == "omega" else c), ok


def jacobian(flow, cam, T, omega, obj, mask=None):
    """Analytic de/d(t1, t2, Omega) (5 columns; rotation (H, W, 2, 5))."""
    x, y, ok, u, v, Bu, Bv = pixel_terms(flow, cam, mask)
    J = np.zeros(x.shape + (5,)) if obj != "rotation" else np.zeros(x.shape + (2, 5))
    if obj == "rotation":
        J[..., 0, 2:] = -Bu
        J[..., 1, 2:] = -Bv
        return J
    om = np.zeros(3) if obj in ("ml2-t", "mlab-t") else np.asarray(omega, float)
    rx, ry = u - Bu @ om, v - Bv @ om
    T = np.asarray(T, float)
    ax, ay = -T[0] + x * T[2], -T[1] + y * T[2]
    na = np.hypot(ax, ay)
    e = (ax * ry - ay * rx) / na
    ml2 = obj.startswith("ml2") or obj == "omega"
    for k, t in enumerate(tangent(T)):
        dx, dy = -t[0] + x * t[2], -t[1] + y * t[2]
        cross = dx * ry - dy * rx
        J[..., k] = cross / na - e * (ax * dx + ay * dy) / na ** 2 if ml2 else cross
    if obj not in ("ml2-t", "mlab-t"):
        for j in range(3):
            cr = -(ax * Bv[..., j] - ay * Bu[..., j])
            J[..., 2 + j] = cr / na if ml2 else cr
    return J


def noise_share(flow, cam, T, omega, obj, mask=None):
    """N (2 x 2): the expected part of sum J_T J_T^T that the flow noise
    itself contributes (J_T is linear in the flow): per pixel
    sigma_i^2 grad_u J_a . grad_u J_b with sigma_i^2 = e^2 / |grad_u e|^2,
    written with the gradients computed by finite differences of the
    reference Jacobian in the flow (the map is linear)."""
    h, w = flow.shape[:2]
    e, ok = residuals(flow, cam, T, omega, obj, mask)
    f0 = flow.astype(np.float64)
    grads_J, grads_e = [], []
    for comp, f in ((0, cam.fx), (1, cam.fy)):
        d = np.zeros_like(f0)
        d[..., comp] = f  # a unit step of the normalised flow
        Jp = jacobian(f0 + d, cam, T, omega, obj, mask)[..., :2]
        Jm = jacobian(f0 - d, cam, T, omega, obj, mask)[..., :2]
        ep = residuals(f0 + d, cam, T, omega, obj, mask)[0]
        em = residuals(f0 - d, cam, T, omega, obj, mask)[0]
        grads_J.append((Jp - Jm) / 2)
        grads_e.append((ep - em) / 2)
    gJ = np.stack(grads_J, -1)            # (H, W, 2 params, 2 flow components)
    ge2 = grads_e[0] ** 2 + grads_e[1] ** 2
    s2 = np.where(ok, e ** 2 / np.where(ge2 > 0, ge2, 1), 0)
    return np.einsum("hw,hwak,hwbk->hwab", s2, gJ, gJ), ok


def lag_kappa(E, row_step=1):
    """kappa = (1 + 2 sum rho_x)(1 + 2 sum rho_y), Sokal window at the first
    lag with rho < 2 / sqrt(pairs), trapezoid rule between the lags."""
    h = E.shape[0]
    rows = np.arange(0, h, row_step)
    factors = []
    for axis in (1, 0):
        area, pk, pr = 0.0, 0, 1.0
        for k in LAGS:
            if axis == 1:
                a, b = E[rows, :-k] if k < E.shape[1] else E[rows, :0], E[rows, k:]
            else:
                r = rows[rows + k < h]
                a, b = E[r], E[r + k]
            m = np.isfinite(a) & np.isfinite(b)
            n = m.sum()
            aa, bb = (a[m] ** 2).sum(), (b[m] ** 2).sum()
            if n < 10 or aa <= 0 or bb <= 0:
                break
            rho = (a[m] * b[m]).sum() / math.sqrt(aa * bb)
            if rho < 2 / math.sqrt(n):
                break
            area += 0.5 * (pr + rho) * (k - pk)
            pk, pr = k, rho
        s = area - 0.5 + 0.5 * pr if pk > 0 else 0.0
        factors.append(max(1.0, 1 + 2 * s))
    return factors[0] * factors[1]


def row_step(w, h):
    """Fields of more than 2 x 65536 pixels: the sums from every n-th row
    (at least 65536 pixels, at least 8 rows), scaled by the sampling."""
    return int(max(1, min(w * h // 65536, max(1, h // 8))))


def reference_cov(flow, cam, T, omega, obj, mask=None, weights=None, with_h=False):
    """(cov 5 x 5, sigma_px, kappa) of objective obj at (T, Omega); with_h:
    also the signal's H (5 x 5, the noise's share of the T block removed)."""
    h, w = flow.shape[:2]
    e, ok = residuals(flow, cam, T, omega, obj, mask)
    J = jacobian(flow, cam, T, omega, obj, mask)
    wt = np.ones((h, w)) if weights is None else np.asarray(weights, np.float64)
    ok &= wt > 0
    wt = np.where(ok, wt, 0.0)
    step = row_step(w, h)
    ok_all = ok.copy()
    sampled = np.zeros(h, bool)
    sampled[::step] = True
    ok &= sampled[:, None]
    wt = wt * (h / sampled.sum())  # the sampled rows stand for all
    idx = {"ml2": [0, 1, 2, 3, 4], "mlab": [0, 1, 2, 3, 4], "ml2-t": [0, 1],
           "mlab-t": [0, 1], "rotation": [2, 3, 4], "omega": [2, 3, 4]}[obj]
    px = math.sqrt(cam.fx * cam.fy)
    if obj == "rotation":
        Jo = J[ok][..., idx]                      # (N, 2, 3)
        H = np.einsum("n,nki,nkj->ij", wt[ok], Jo, Jo)
        g = np.einsum("nk,nki->ni", e[ok], Jo)    # the pixel's score
        S = np.einsum("n,ni,nj->ij", wt[ok] ** 2 / (h / sampled.sum()), g, g)
        nobs, p = 2 * ok.sum() * h / sampled.sum(), 3
        epx2 = (e[ok, 0] * cam.fx) ** 2 + (e[ok, 1] * cam.fy) ** 2
        sigma = math.sqrt((wt[ok] * epx2).sum() / (2 * wt[ok].sum() - 3))
        res = (e[..., 0] * cam.fx + e[..., 1] * cam.fy) / math.sqrt(2)
    else:
        Jo = J[ok][:, idx]
        H = np.einsum("n,ni,nj->ij", wt[ok], Jo, Jo)
        # the weights carry the sampling factor once; S's w^2 would carry it
        # twice: S gets it once, as the other sums
        if obj != "omega":  # the T block less the noise's own share
            N, _ = noise_share(flow, cam, T, omega, obj, mask)
            H[:2, :2] -= np.einsum("n,nab->ab", wt[ok], N[ok])
        f = h / sampled.sum()
        S = np.einsum("n,n,ni,nj->ij", wt[ok] ** 2 / f, e[ok] ** 2, Jo, Jo)
        nobs, p = ok.sum() * f, PARAMS[obj]
        perp = residuals(flow, cam, T, omega, "ml2" if obj in ("ml2", "mlab", "omega")
                         else "ml2-t", mask)[0]
        sigma = math.sqrt((wt[ok] * (perp[ok] * px) ** 2).sum() / (wt[ok].sum() - p))
        res = e * (px if obj.startswith("ml2") or obj == "omega" else 1.0)
    wt0 = wt / (h / sampled.sum())
    E = np.where(ok_all, np.sqrt(wt0) * res, np.nan).astype(np.float32).astype(np.float64)
    kappa = lag_kappa(E, step)
    Hi = np.linalg.inv(H)
    C = np.zeros((5, 5))
    C[np.ix_(idx, idx)] = kappa * nobs / (nobs - p) * Hi @ S @ Hi
    if with_h:
        return C, sigma, kappa, H
    return C, sigma, kappa


def focus_weights(flow, cam, start, T, mask=None):
    """bh-ml2's pixels (general.c, focus_bound): 0 where |A T|^2 < (4 sigma /
    median |1/Z|)^2, sigma = 1.4826 median |e| of its residual across A T and
    1/Z = (A T) . (u - B Omega) / |A T|^2 ([EB] eq. 15), both at the starting
    estimate ``start`` (bh-general's; for subspace-optimized, subspace_optimized.c
    phi_disc, the final estimate itself)."""
    x, y, ok, u, v, Bu, Bv = pixel_terms(flow, cam, mask)
    T0, om = np.asarray(start.T, float), np.asarray(start.omega, float)
    ax, ay = -T0[0] + x * T0[2], -T0[1] + y * T0[2]
    rx, ry = u - Bu @ om, v - Bv @ om
    n2 = ax * ax + ay * ay
    use = ok & (n2 >= 1e-12)
    rho = np.abs((ax * rx + ay * ry) / np.where(use, n2, 1))[use]
    e = np.abs((ax * ry - ay * rx) / np.sqrt(np.where(use, n2, 1)))[use]
    # the medians as the library takes them: the element of rank n // 2
    med = np.partition(rho, rho.size // 2)[rho.size // 2]
    sigma = 1.4826 * np.partition(e, e.size // 2)[e.size // 2]
    amin2 = (4 * sigma / med) ** 2
    T = np.asarray(T, float)
    bx, by = -T[0] + x * T[2], -T[1] + y * T[2]
    return (bx * bx + by * by >= amin2).astype(np.float64)


def reference_mlab_bias(flow, cam, T, H, sigma, mask=None, weights=None):
    """The first-order noise bias of an ML_ab estimate in T's tangent basis:
    E[sum e^2] = E_clean + s^2 T^T Q T (Q = sum A^T A over the valid pixels,
    s = sigma_px / sqrt(fx fy)), so b = -Hs^-1 s^2 E^T Q T with Hs the
    Schur complement of the signal's H (Omega profiled out)."""
    h, w = flow.shape[:2]
    x, y = coords(w, h, cam)
    ok = valid(flow, mask)
    wt = np.ones((h, w)) if weights is None else np.asarray(weights, np.float64)
    ok &= wt > 0
    x, y, wt = x[ok], y[ok], wt[ok]
    Q = np.array([[wt.sum(), 0, -(wt * x).sum()], [0, wt.sum(), -(wt * y).sum()],
                  [-(wt * x).sum(), -(wt * y).sum(), (wt * (x * x + y * y)).sum()]])
    Hs = H[:2, :2] - H[:2, 2:] @ np.linalg.solve(H[2:, 2:], H[2:, :2])
    E = np.stack(tangent(T), 1)
    s2 = sigma ** 2 / (cam.fx * cam.fy)
    return -np.linalg.solve(Hs, s2 * E.T @ Q @ np.asarray(T, float))


def assert_cov_close(C, R, rtol):
    """Elementwise, relative to sqrt(R_ii R_jj) (correlation scale); rtol a
    number or a 5 x 5 array of per-entry bounds."""
    d = np.sqrt(np.maximum(np.diag(R), 0))
    scale = np.outer(d, d)
    on = scale > 0
    assert np.all(C[~on] == 0)
    rtol = np.broadcast_to(np.asarray(rtol, float), C.shape)
    np.testing.assert_array_less(np.abs(C - R)[on] / scale[on], rtol[on])


def mlab_bias_tol():
    """Bounds for a covariance whose T block carries b b^T (bh-general): 1e-7
    there (b's Q comes from the moments pass, whose geometric sums carry
    float32 partial sums: 3e-8 measured at 403 x 341), 1e-9 elsewhere, as for
    every other covariance (the Omega block and the T-Omega terms do not
    hold b)."""
    tol = np.full((5, 5), 1e-9)
    tol[:2, :2] = 1e-7
    return tol


# ---- scenes ------------------------------------------------------------------
def noisy_scene(rng, w, h, cam, T, omega, noise=0.3, zmin=2, zmax=10):
    depth = ref.random_depth(rng, w, h, zmin, zmax)
    flow = ref.motion_field(w, h, cam, ref.unit(T), omega, depth)
    return (flow + rng.normal(0, noise, flow.shape)).astype(np.float32)


CAMS = [(96, 72, flowmotion.Camera(90.0, 90.0, 47.5, 35.5)),
        (83, 61, flowmotion.Camera(70.0, 78.0, 30.0, 33.0)),  # off-centre, fx != fy
        (403, 341, flowmotion.Camera(350.0, 350.0, 201.0, 170.0))]  # sums of every 2nd row


# ---- the Jacobians by finite differences ------------------------------------
@pytest.mark.parametrize("obj", ["ml2", "mlab", "ml2-t", "mlab-t", "rotation"])
def test_reference_jacobian_by_finite_differences(rng, obj):
    w, h, cam = CAMS[1]
    T, omega = ref.unit((0.3, -0.2, 1.0)), np.array([0.01, -0.02, 0.015])
    flow = noisy_scene(rng, w, h, cam, T, omega, noise=0.5)
    J = jacobian(flow, cam, T, omega, obj)
    e1, e2 = tangent(T)
    step = 1e-6

    def e_at(theta):
        Tt = T + theta[0] * e1 + theta[1] * e2
        Tt = Tt / np.linalg.norm(Tt)
        return residuals(flow, cam, Tt, omega + theta[2:], obj)[0]

    for k in range(5):
        if obj in ("ml2-t", "mlab-t") and k >= 2 or obj == "rotation" and k < 2:
            continue
        d = np.zeros(5)
        d[k] = step
        fd = (e_at(d) - e_at(-d)) / (2 * step)
        an = J[..., k] if obj != "rotation" else J[..., k]
        scale = np.abs(an).max()
        # central differences: error O(step^2 e''') plus rounding 1e-16 / step
        np.testing.assert_allclose(fd, an, rtol=0, atol=1e-7 * scale)


# ---- the library against the reference ----------------------------------------
@pytest.mark.parametrize("cam_i", [0, 1, 2])
@pytest.mark.parametrize("method,obj", [("bh-ml2", "ml2"), ("bh-general", "mlab")])
def test_general_motion_covariance_matches_reference(ctx, rng, cam_i, method, obj):
    w, h, cam = CAMS[cam_i]
    T, omega = ref.unit((0.4, -0.1, 1.0)), np.array([0.002, -0.001, 0.003])
    flow = noisy_scene(rng, w, h, cam, T, omega, noise=0.3)
    flow[3, 5] = np.nan  # an invalid pixel
    mask = np.ones((h, w), np.uint8)
    mask[10:14, 20:30] = 0
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method=method, mask=mask)
        start = plan.estimate(flow, method="bh-general", mask=mask)
    # bh-ml2 leaves out the pixels near the focus of expansion (general.c)
    fw = focus_weights(flow, cam, start, m.T, mask) if method == "bh-ml2" else None
    if fw is not None:
        assert 0 < (fw == 0).sum() < 0.05 * fw.size  # some pixels, not many
    C, sigma, kappa, H = reference_cov(flow, cam, m.T, m.omega, obj, mask, weights=fw,
                                       with_h=True)
    if method == "bh-general":  # the cone of the mean squared error (covariance.c)
        b = reference_mlab_bias(flow, cam, m.T, H, sigma, mask)
        C[:2, :2] += np.outer(b, b)
    e1, e2 = tangent(m.T)
    np.testing.assert_allclose(m.tangent, np.stack([e1, e2], 1), rtol=0, atol=1e-15)
    assert m.kappa == pytest.approx(kappa, rel=1e-9)
    tol = 1e-7 if method == "bh-general" else 1e-9  # see mlab_bias_tol
    assert_cov_close(m.cov, C, mlab_bias_tol() if method == "bh-general" else 1e-9)
    assert m.sigma_px == pytest.approx(sigma, rel=1e-9)
    assert m.T_sigma_deg == pytest.approx(math.degrees(math.sqrt(C[0, 0] + C[1, 1])), rel=tol)
    # the noise estimate is the noise (0.3 px per component)
    assert m.sigma_px == pytest.approx(0.3, rel=0.05)


@pytest.mark.parametrize("method", ["bh-translation", "bh-translation-wz",
                                    "bh-translation-uv", "bh-lagrange"])
def test_translation_covariance_matches_reference(ctx, rng, method):
    w, h, cam = CAMS[1]
    T = ref.unit((0.3, 0.2, 1.0))
    flow = noisy_scene(rng, w, h, cam, T, (0, 0, 0), noise=0.2)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method=method)
    C, sigma, kappa = reference_cov(flow, cam, m.T, m.omega, "mlab-t")
    assert m.model == "translation"
    assert m.kappa == pytest.approx(kappa, rel=1e-9)
    assert_cov_close(m.cov, C, 1e-9)
    assert np.all(m.cov[2:] == 0) and np.all(m.cov[:, 2:] == 0)
    assert m.sigma_px == pytest.approx(sigma, rel=1e-9)
    assert m.sigma_px == pytest.approx(0.2, rel=0.05)


def test_rotation_covariance_matches_reference(ctx, rng):
    w, h, cam = CAMS[1]
    omega = np.array([0.01, -0.02, 0.015])
    flow = ref.motion_field(w, h, cam, (0, 0, 0), omega, np.ones((h, w)))
    flow = (flow + rng.normal(0, 0.2, flow.shape)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-rotation")
    C, sigma, kappa = reference_cov(flow, cam, m.T, m.omega, "rotation")
    assert m.T_sigma_deg == 0 and np.all(m.tangent == 0)
    assert m.kappa == pytest.approx(kappa, rel=1e-9)
    assert_cov_close(m.cov, C, 1e-9)
    assert m.sigma_px == pytest.approx(sigma, rel=1e-9)
    assert m.sigma_px == pytest.approx(0.2, rel=0.05)
    # Omega's error against its predicted sd: within 4 sigma per component
    assert np.all(np.abs(m.omega - omega) < 4 * np.sqrt(np.diag(m.cov)[2:]))


def test_rotation_given_covariance_matches_reference(ctx, rng):
    w, h, cam = CAMS[0]
    T, omega = ref.unit((0.4, -0.1, 1.0)), np.array([0.002, -0.001, 0.003])
    flow = noisy_scene(rng, w, h, cam, T, omega, noise=0.3)
    with ctx.plan(w, h, cam) as plan:
        m = plan.rotation_given(flow, T)
    C, sigma, kappa = reference_cov(flow, cam, m.T, m.omega, "omega")
    assert m.T_sigma_deg == 0
    assert_cov_close(m.cov, C, 1e-9)
    assert m.sigma_px == pytest.approx(sigma, rel=1e-9)


def test_robust_covariance_uses_the_weights(ctx, rng):
    """Robust bh-general: the IRLS weights in H and S (weighted ML_ab)."""
    w, h, cam = CAMS[0]
    T, omega = ref.unit((0.4, -0.1, 1.0)), np.array([0.002, -0.001, 0.003])
    flow = noisy_scene(rng, w, h, cam, T, omega, noise=0.3)
    flow[:20, :30] += 3.0  # a region that moves on its own
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-general", robust="tukey")
    assert m.weights[:20, :30].mean() < 0.05
    C, sigma, kappa, H = reference_cov(flow, cam, m.T, m.omega, "mlab", weights=m.weights,
                                       with_h=True)
    b = reference_mlab_bias(flow, cam, m.T, H, sigma, weights=m.weights)
    C[:2, :2] += np.outer(b, b)  # the cone of the mean squared error
    assert m.kappa == pytest.approx(kappa, rel=1e-9)
    assert_cov_close(m.cov, C, mlab_bias_tol())  # Q from the weighted moments
    assert m.sigma_px == pytest.approx(sigma, rel=1e-9)


def test_kappa_of_correlated_residuals(ctx, rng):
    """Smoothed noise (correlation length ~ 4 px) inflates kappa well above 1,
    and the library's kappa is the reference's; white noise gives ~1."""
    w, h, cam = CAMS[0]
    T, omega = ref.unit((0.4, -0.1, 1.0)), np.array([0.002, -0.001, 0.003])
    depth = ref.random_depth(rng, w, h, 2, 10)
    clean = ref.motion_field(w, h, cam, T, omega, depth)
    white = rng.normal(0, 0.3, clean.shape)
    k = np.exp(-0.5 * (np.arange(-8, 9) / 3.0) ** 2)
    k /= np.sqrt((k ** 2).sum())
    smooth = white.copy()
    for ax in (0, 1):
        smooth = np.apply_along_axis(lambda s: np.convolve(s, k, "same"), ax, smooth)
    with ctx.plan(w, h, cam) as plan:
        mw = plan.estimate((clean + white).astype(np.float32), method="bh-ml2")
        ms = plan.estimate((clean + smooth).astype(np.float32), method="bh-ml2")
        starts = [plan.estimate(f.astype(np.float32), method="bh-general")
                  for f in (clean + white, clean + smooth)]
    assert 1 <= mw.kappa < 1.2
    # smoothing white noise by a Gaussian of sd 3 px gives a Gaussian
    # correlation of sd 3 sqrt(2): summed over all lags sqrt(2 pi) 3 sqrt(2) =
    # 10.6 per axis, kappa ~ 113 (the trapezoid over the sparse lags and the
    # window overestimate it somewhat)
    assert 80 < ms.kappa < 200
    for m, f, st in ((mw, clean + white, starts[0]), (ms, clean + smooth, starts[1])):
        f = f.astype(np.float32)
        _, _, kappa = reference_cov(f, cam, m.T, m.omega, "ml2",
                                    weights=focus_weights(f, cam, st, m.T))
        # the lag sums are float32 products summed 64 to a lane before the fold
        # into double: relative error below 64 FLT_EPSILON ~ 8e-6
        assert m.kappa == pytest.approx(kappa, rel=1e-5)


def test_pure_rotation_reports_an_undetermined_T(ctx, rng):
    """No translation: the T block is not a small number. The noise-corrected
    H of bh-general is no longer positive definite (or nearly so); ML_2's T
    sits where a few pixels next to the focus of expansion fit the noise (its
    Gauss-Newton H is large): the weak-translation flag decides."""
    w, h, cam = CAMS[0]
    omega = np.array([0.002, -0.001, 0.003])
    flow = ref.motion_field(w, h, cam, (0, 0, 0), omega, np.ones((h, w)))
    flow = (flow + rng.normal(0, 0.05, flow.shape)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        for method in ("bh-general", "bh-ml2"):
            m = plan.estimate(flow, method=method)
            assert m.weak_translation
            assert m.T_sigma_deg == pytest.approx(180), (method, m.T_sigma_deg)
            assert np.all(np.isfinite(m.cov))


# ---- the subspace family at the constraint level ([EB] section 3) ------------
def reference_constraints(flow, cam, k=7, S=8):
    """tau_j (float64), their centres' noise matrices M_j (sigma = 1 px,
    [EB] eq. 6-7 summed over the patch pixel by pixel) and the grid shape;
    invalid patches give NaN rows."""
    h, w = flow.shape[:2]
    ok = valid(flow)
    f = np.where(ok[..., None], flow.astype(np.float64), 0.0)
    xs, ys = ref.grid(w, h, cam)
    u, v = f[..., 0] / cam.fx, f[..., 1] / cam.fy
    q = np.stack([v, -u, u * ys - v * xs], -1)
    c = mask_coefficients(k, False)
    r = k // 2
    ncx, ncy = (w - k) // S + 1, (h - k) // S + 1
    x0 = r + ((w - k) - (ncx - 1) * S) // 2
    y0 = r + ((h - k) - (ncy - 1) * S) // 2
    su2, sv2 = 1 / cam.fx ** 2, 1 / cam.fy ** 2
    taus = np.full((ncy, ncx, 3), np.nan)
    Ms = np.zeros((ncy, ncx, 3, 3))
    for i in range(ncy):
        for j in range(ncx):
            rc, cc = y0 + i * S, x0 + j * S
            sl = (slice(rc - r, rc + r + 1), slice(cc - r, cc + r + 1))
            X, Y, c2 = xs[sl], ys[sl], c ** 2
            Ms[i, j] = [[np.sum(c2 * sv2), 0, -np.sum(c2 * X * sv2)],
                        [0, np.sum(c2 * su2), -np.sum(c2 * Y * su2)],
                        [-np.sum(c2 * X * sv2), -np.sum(c2 * Y * su2),
                         np.sum(c2 * (Y * Y * su2 + X * X * sv2))]]
            if ok[sl].all():
                taus[i, j] = np.einsum("ab,abk->k", c, q[sl])
    return taus, Ms


def reference_subspace_cov(flow, cam, T, method, sigma_known=None):
    """The T block (2 x 2, tangent basis of T) of [EB] 3 generalised:
    A2 dt = -Q (dD) T, Cov((dD) T) = sigma^2 sum (T^T M_j T) tau_j tau_j^T."""
    taus, Ms = reference_constraints(flow, cam)
    okc = np.isfinite(taus[..., 0])
    tau, M = taus[okc], Ms[okc]
    D = tau.T @ tau
    Msum = M.sum(0)
    whitened = method == "subspace-whitened" or (method == "subspace-unbiased"
                                                 and sigma_known is None)
    Mp = Msum if whitened else np.eye(3)
    Dt = D - (sigma_known ** 2 * Msum if method == "subspace-unbiased" and sigma_known else 0)
    lam = T @ Dt @ T / (T @ Mp @ T)
    E = np.stack(tangent(T), 1)
    A2 = E.T @ (Dt - lam * Mp) @ E
    Q = E.T @ (np.eye(3) - np.outer(Mp @ T, T) / (T @ Mp @ T))
    tmt = np.einsum("i,nij,j->n", T, M, T)
    rn = tau @ T / np.sqrt(tmt)
    s2 = (rn ** 2).sum() / (len(rn) - 2)
    S = s2 * np.einsum("n,ni,nj->ij", tmt, tau, tau)
    grid = np.full(okc.shape, np.nan)
    grid[okc] = rn
    kappa = lag_kappa(grid.astype(np.float32).astype(np.float64))
    A2i = np.linalg.inv(A2)
    return kappa * A2i @ Q @ S @ Q.T @ A2i, kappa


@pytest.mark.parametrize("method", ["subspace-biased", "subspace-unbiased",
                                    "subspace-whitened"])
def test_subspace_covariance_matches_reference(ctx, rng, method):
    """The constraint vectors are float32 sums in the library (k^2 = 49 terms
    c q of the patch): their rounding, relative to the constraint's size, is
    ~ 7 FLT_EPSILON, and tau . T (the residual, ~ noise) loses the ratio
    |tau| / |tau . T| (~ 20 here) of it: ~1e-5 relative in sigma^2 and the
    covariance. The Omega block is checked against the ML_2 reference."""
    w, h, cam = CAMS[0]
    T, omega = ref.unit((0.4, -0.1, 1.0)), np.array([0.002, -0.001, 0.003])
    flow = noisy_scene(rng, w, h, cam, T, omega, noise=0.3)
    sigma_n = 0.3 if method == "subspace-unbiased" else None
    with ctx.plan(w, h, cam, **({"sigma_n": sigma_n} if sigma_n else {})) as plan:
        m = plan.estimate(flow, method=method)
    Ctt, kappa_c = reference_subspace_cov(flow, cam, m.T, method, sigma_n)
    assert m.kappa == pytest.approx(kappa_c, rel=1e-4)
    R = np.zeros((5, 5))
    R[:2, :2] = Ctt
    # Omega: its own (ML_2 sandwich given T) plus G Ctt G^T, G = -H_OO^-1 H_OT
    e, ok = residuals(flow, cam, m.T, m.omega, "ml2")
    J = jacobian(flow, cam, m.T, m.omega, "ml2")[ok]
    H = J.T @ J
    Sx = np.einsum("n,ni,nj->ij", e[ok] ** 2, J, J)
    E_img = np.where(ok, e * math.sqrt(cam.fx * cam.fy), np.nan)
    kpx = lag_kappa(E_img.astype(np.float32).astype(np.float64))
    n = ok.sum()
    Hoo_i = np.linalg.inv(H[2:, 2:])
    G = -Hoo_i @ H[2:, :2]
    R[2:, 2:] = kpx * n / (n - 5) * Hoo_i @ Sx[2:, 2:] @ Hoo_i + G @ Ctt @ G.T
    R[2:, :2] = G @ Ctt
    R[:2, 2:] = R[2:, :2].T
    assert_cov_close(m.cov, R, 1e-5)


def test_optimized_covariance_matches_reference(ctx, rng):
    """subspace-optimized: in-plane ML_2 (with Omega) plus the tilt of the
    v1-v2 plane, written again here from the formulas of subspace.c."""
    w, h, cam = CAMS[0]
    T, omega = ref.unit((0.4, -0.1, 1.0)), np.array([0.002, -0.001, 0.003])
    flow = noisy_scene(rng, w, h, cam, T, omega, noise=0.3)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="subspace-optimized")
    Tm = m.T
    taus, Ms = reference_constraints(flow, cam)
    okc = np.isfinite(taus[..., 0])
    tau, M = taus[okc], Ms[okc]
    vals, V = np.linalg.eigh(tau.T @ tau)
    v1, v2, v3 = V.T
    g = -((Tm @ v1) * v1 / (vals[2] - vals[0]) + (Tm @ v2) * v2 / (vals[2] - vals[1]))
    hj = (tau @ v3)[:, None] * g + (tau @ g)[:, None] * v3
    tmt = np.einsum("i,nij,j->n", Tm, M, Tm)
    rn = tau @ Tm / np.sqrt(tmt)
    grid = np.full(okc.shape, np.nan)
    grid[okc] = rn
    kappa_c = lag_kappa(grid.astype(np.float32).astype(np.float64))
    var_o = kappa_c * (rn ** 2).sum() / (len(rn) - 2) * np.einsum("ni,nij,nj->", hj, M, hj)
    # ML_2 sums at the estimate, in the basis (e_phi, o, Omega), without the
    # pixels near the focus of expansion (subspace_optimized.c, phi_disc: the
    # disc at the final T, its bound from the residuals there)
    fw = focus_weights(flow, cam, m, Tm) > 0
    assert 0 < (~fw).sum() < 0.05 * fw.size  # some pixels, not many
    e, ok_all = residuals(flow, cam, Tm, m.omega, "ml2")
    ok = ok_all & fw
    J = jacobian(flow, cam, Tm, m.omega, "ml2")[ok]
    H = J.T @ J
    N, _ = noise_share(flow, cam, Tm, m.omega, "ml2")
    H[:2, :2] -= N[ok].sum(0)
    Sx = np.einsum("n,ni,nj->ij", e[ok] ** 2, J, J)
    E = np.stack(tangent(Tm), 1)
    eph = np.cross(v3, Tm)
    eph /= np.linalg.norm(eph)
    vo = v3 - (v3 @ Tm) * Tm
    vo /= np.linalg.norm(vo)
    Rb = np.eye(5)
    Rb[:2, 0], Rb[:2, 1] = E.T @ eph, E.T @ vo
    Hr, Sr = Rb.T @ H @ Rb, Rb.T @ Sx @ Rb
    P = [0, 2, 3, 4]
    E_img = np.where(ok_all, np.where(fw, e, 0.0) * math.sqrt(cam.fx * cam.fy), np.nan)
    kpx = lag_kappa(E_img.astype(np.float32).astype(np.float64))
    n = ok.sum()
    Hi = np.linalg.inv(Hr[np.ix_(P, P)])
    Cn = np.zeros((5, 5))
    b = Hi @ Hr[P, 1]
    Cn[np.ix_(P, P)] = kpx * n / (n - 4) * Hi @ Sr[np.ix_(P, P)] @ Hi + np.outer(b, b) * var_o
    Cn[P, 1] = Cn[1, P] = -b * var_o
    Cn[1, 1] = var_o
    assert_cov_close(m.cov, Rb @ Cn @ Rb.T, 1e-5)


# ---- calibration (issue 11 item 2) ----------------------------------------------
# The published table (bench/results/README.md, `python -m flowmotion.experiments
# calibration`) runs 500 trials on 8 scenes; here 150 trials on the first four
# (both FOVs, both angles, both noise kinds, both levels) and a band of 3.5
# binomial standard deviations around the nominal coverage: the 95% cone must
# hold the truth in at least 95% - 3.5 sd (sd = 1.8 points at n = 150; an
# overconfident covariance, T_sigma half the truth, would cover ~53%) and the
# 50% cone in 50% +- 3.5 sd (+-14 points; a covariance twice too large would
# cover ~94%).
CAL_TRIALS = 150


def band(p, n, k=3.5):
    sd = math.sqrt(p * (1 - p) / n)
    return p - k * sd, p + k * sd


@pytest.mark.parametrize("scene", range(4))
def test_covariance_is_calibrated(ctx, scene):
    from flowmotion import experiments

    fov, ang, kind, rho = experiments.CALIBRATION_SCENES[scene]
    _, rows = experiments.calibration_scene(fov, ang, kind, rho, CAL_TRIALS, seed=7,
                                            methods=experiments.CALIBRATED, ctx=ctx)
    lo95, _ = band(0.95, CAL_TRIALS)
    lo50, hi50 = band(0.5, CAL_TRIALS)
    for r in rows:
        print(r["method"], fov, ang, kind, rho, r["coverage95"], r["coverage50"])
        assert r["failed"] == 0
        # auto in scene 1 (FOV 30, 30 deg off, Laplace 5%) held 82% / 31% here with
        # Tukey's final weights alone, which bias ML_2 for noise that is not
        # isotropic; auto's choice of its final set (auto.c, final_set_choice)
        # is what makes it pass
        assert r["coverage95"] >= lo95, r
        assert lo50 <= r["coverage50"] <= hi50, r
        if r["method"] == "subspace-whitened":
            # [EB] 3.5's bias of the whitened estimate is negligible against its
            # spread in these scenes: the cone with the bias would still cover 95%
            assert r["coverage95_bias_predicted"] > 0.94


def test_noncentral_coverage():
    """P(chi'^2_2(lam) <= x) against a Monte Carlo of the definition."""
    from flowmotion import experiments

    g = np.random.default_rng(3)
    for lam in (0.0, 0.5, 4.0, 20.0):
        z = g.standard_normal((200000, 2)) + np.array([math.sqrt(lam), 0.0])
        mc = np.mean((z ** 2).sum(1) <= experiments.CHI2_2_95)
        assert abs(experiments.noncentral_coverage(lam) - mc) < 4 * math.sqrt(0.25 / 200000)
    assert abs(experiments.noncentral_coverage(0.0) - 0.95) < 1e-3


# ---- Yosemite: kappa for correlated residuals (issue 11 item 2) -----------------
YOS_T = ref.unit((-0.0046, -0.1721, 0.9851))  # the data's README (ground-truth fit)


@pytest.mark.parametrize("case", ["hs-full-frame", "gt-ground"])
def test_yosemite_T_sigma_tracks_the_actual_error(ctx, yosemite, case):
    """Horn-Schunck flow (defaults) of yos09 -> yos10 on the full frame, sky
    included, by robust (Tukey) bh-ml2, the pipeline of method auto; and the
    ground-truth flow on the ground mask by plain bh-ml2. The residuals are
    correlated over hundreds of pixels (kappa ~ 200-800); T_sigma_deg must be
    within a factor 3 of the actual angular error of T (the issue's
    criterion; measured 0.38 vs 0.28 deg and 0.003 vs 0.008 deg)."""
    import warnings

    from conftest import YOSEMITE
    from flowmotion import io as fmio
    from flowmotion.flow import FlowWarning, horn_schunck

    gt, ground, cam = yosemite
    if case == "hs-full-frame":
        f9, f10 = YOSEMITE / "frames" / "yos09.pgm", YOSEMITE / "frames" / "yos10.pgm"
        if not f9.exists() or not f10.exists():
            pytest.skip("../shared/data/yosemite/frames is not present")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FlowWarning)
            flow = horn_schunck(fmio.read_gray(f9), fmio.read_gray(f10), context=ctx)
        mask, robust = None, "tukey"
    else:
        flow, mask, robust = gt, ground, None
    with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
        m = plan.estimate(flow, mask=mask, method="bh-ml2", robust=robust)
    err = float(np.degrees(ref.angle(m.T, YOS_T)))
    print(f"Yosemite {case}: error {err:.4f} deg, T_sigma {m.T_sigma_deg:.4f} deg, "
          f"kappa {m.kappa:.0f}, sigma_px {m.sigma_px:.4f}")
    assert m.kappa > 50  # correlated residuals seen
    assert err / 3 <= m.T_sigma_deg <= 3 * err


def test_covariance_option_off_skips_it_and_changes_nothing_else(ctx, rng):
    """covariance=False (throughput): T and Omega bit for bit those of the
    default plan, cov and tangent None, T_sigma_deg / sigma_px / kappa NaN;
    batches and robust calls too; auto, and the subspace methods while the
    pixel check is on, keep their covariance (they need it)."""
    from flowmotion import synth
    sc = synth.scene(64, 48, fov=56, T=(0.38, -0.1, 0.92), omega=(0.002, -0.001, 0.003),
                     rho=0.05, rng=rng)
    flow = np.ascontiguousarray(sc.flow, np.float32)
    full = ctx.plan(64, 48, sc.camera)
    fast = ctx.plan(64, 48, sc.camera, covariance=False)
    fast_nopc = ctx.plan(64, 48, sc.camera, covariance=False, pixel_check=False)
    for method in ["bh-translation", "bh-rotation", "bh-general", "bh-ml2",
                   "subspace-whitened", "subspace-optimized", "auto"]:
        for robust in [None, "tukey"]:
            a = full.estimate(flow, method=method, robust=robust)
            for plan, pc in [(fast, True), (fast_nopc, False)]:
                b = plan.estimate(flow, method=method, robust=robust)
                assert np.array_equal(a.T, b.T) and np.array_equal(a.omega, b.omega)
                kept = method == "auto" or (method.startswith("subspace") and pc)
                if kept:
                    assert np.array_equal(a.cov, b.cov) and a.T_sigma_deg == b.T_sigma_deg
                else:
                    assert b.cov is None and b.tangent is None, (method, robust, pc)
                    assert math.isnan(b.T_sigma_deg) and math.isnan(b.sigma_px)
                    assert math.isnan(b.kappa)
                    assert a.cov is not None and math.isfinite(a.T_sigma_deg)
    many = fast.estimate_many(np.stack([flow, flow]), method="bh-general")
    one = full.estimate(flow, method="bh-general")
    assert all(np.array_equal(m.T, one.T) and m.cov is None for m in many)
    with pytest.raises(TypeError, match="covariance"):
        ctx.plan(64, 48, sc.camera, covariance="no")


# ---- the ML_2 minimum to precision (general.c's Gauss-Newton) ------------------
def test_ml2_estimate_is_the_objective_minimum(ctx):
    """bh-ml2 at 640 x 480 (the bench's scene, 0.1 px noise): at the returned
    (T, Omega) the float64 reference gradient of the ML_2 objective ([BH]
    eq. 17, its pixels) vanishes, i.e. the Gauss-Newton step it implies is
    below 1e-8 rad. Newton with derivatives by central differences stalled
    at the rounding of E there (measured 3.6e-8 rad from the minimum); the
    Gauss-Newton iteration's gradient is the pass's own, in double
    (measured 1.9e-12 rad)."""
    w, h = 640, 480
    cam = flowmotion.Camera(554.2562584220408, 554.2562584220408, 320.0, 240.0)
    rng = np.random.default_rng(5)
    flow = noisy_scene(rng, w, h, cam, (0.449, -0.2494, 0.858), (0.002, -0.001, 0.003),
                       noise=0.1)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-ml2")
        start = plan.estimate(flow, method="bh-general")
    assert m.converged
    x, y, ok, u, v, Bu, Bv = pixel_terms(flow, cam)
    T = np.asarray(m.T, float)
    ax, ay = -T[0] + x * T[2], -T[1] + y * T[2]
    # every pixel but those at the focus of expansion that bh-ml2 leaves out
    ok &= (ax * ax + ay * ay > 1e-12) & (focus_weights(flow, cam, start, T) > 0)
    J = jacobian(flow, cam, T, m.omega, "ml2")[ok]
    rx, ry = u - Bu @ np.asarray(m.omega), v - Bv @ np.asarray(m.omega)
    e = ((ax * ry - ay * rx) / np.hypot(ax, ay))[ok]
    step = np.linalg.solve(J.T @ J, J.T @ e)
    print("Gauss-Newton step from the estimate:", np.hypot(step[0], step[1]), "rad")
    assert np.hypot(step[0], step[1]) < 1e-8


def test_bh_general_cone_covers_its_noise_bias(ctx):
    """64 x 64, FOV 30, T 30 deg off the axis, 5% noise: bh-general (ML_ab)
    is 12 deg off by its noise bias, and its sandwich covariance alone
    (T_sigma 1.2) left every trial outside the 95% cone. With b b^T added
    (covariance.c, fm__covariance_mlab) the cone covers the truth in every
    trial; it is conservative there (T_sigma 41-52 deg: b is evaluated with
    the noise of bh-general's own residuals, inflated by its misfit, and at
    this size the first order overshoots), and at 1% noise about right
    (measured rms error 0.61, rms T_sigma 0.62)."""
    from flowmotion import synth
    a = np.radians(30.0)
    for rho, lo, hi in ((0.05, 0.9, 1.0), (0.01, 0.85, 1.0)):
        sc = synth.scene(64, 64, fov=30, T=(-np.sin(a), 0.0, np.cos(a)),
                         omega=(-0.05, 0.0, -0.1), depth="uniform:2:4", rho=rho, rng=7)
        inside = []
        with ctx.plan(64, 64, sc.camera) as plan:
            for f in sc.trials(20, np.random.default_rng(1)):
                r = plan.estimate(f, method="bh-general")
                inside.append(np.degrees(ref.angle(r.T, sc.T)) <= 2.45 * r.T_sigma_deg)
        assert lo <= np.mean(inside) <= hi, (rho, np.mean(inside))
