"""Issue 10, section 7: the general-motion search finds the best minimum
whatever the principal point (inside the image, at its edge, far outside it,
on either axis), for every general-motion method.

With the principal point far outside the image the pixels see a narrow cone
of directions far off the optical axis: the objective then has a valley,
thousands of times steeper across than along, with local minima along it.
The search used to polish only the lowest lattice point and stopped in one
of them: T reversed (167-174 degrees off) and Omega 7-70 times too large,
flagged converged, although the true T had the smaller residual.

Noise-free fields (the float64 reference model, rounded to float32), so the
errors left are the float32 rounding of the flow and of the kernels' sums.
Bounds: the wrong minima were 10 degrees and more away; the float32 rounding
moves the minimum by at most ~0.03 degrees in these scenes (measured: the
sums' relative rounding, ~1e-7, grows with the cancellation between the
monomials x^i y^j, whose size is set by how far the principal point is from
the image), so 0.1 degrees tells the right minimum from any other with a
margin of 3 either way. Omega is checked against its own scale: the rotation
at the wrong minimum was many times the true one.
"""
import numpy as np
import pytest

import flowmotion
import reference as ref

W, H, FX = 64, 48, 55.4  # 60 degrees horizontal field of view
GENERAL = ["bh-general", "bh-ml2", "subspace-biased", "subspace-dithered",
           "subspace-unbiased", "subspace-whitened", "subspace-optimized"]
# (cx, cy): centred, at the edges and corners, far outside on each axis
CENTRES = [(31.5, 23.5), (0.0, 23.5), (63.0, 47.0), (-31.5, 23.5), (150.0, 23.5),
           (400.0, 23.5), (500.0, 23.5), (600.0, 23.5), (-500.0, 23.5), (31.5, -400.0),
           (31.5, 300.0), (500.0, 400.0)]
# forward, off-axis, and almost lateral motions (the last failed before)
MOTIONS = [((0.44897, -0.24943, 0.85803), (0.002, -0.001, 0.003)),
           ((0.6, 0.0, 0.8), (0.0, 0.0, 0.0)),
           ((-0.1, 1.0, 0.02), (0.002, -0.001, 0.003)),
           ((-0.1, 1.0, 0.02), (0.01, 0.003, -0.002))]


def field(cam, T, omega, seed, w=W, h=H):
    rng = np.random.default_rng(seed)
    depth = ref.random_depth(rng, w, h, 2.0, 10.0)
    return ref.motion_field(w, h, cam, ref.unit(T), omega, depth).astype(np.float32)


FLT_EPS = float(np.finfo(np.float32).eps)


def rotation_condition(cam, T, w=W, h=H):
    """cond(H), H = sum k k^T, k = K T, K = |s|^2 I - s s^T: the normal matrix
    of the rotation for direction T ([BH] eq. 74)."""
    x, y = ref.grid(w, h, cam)
    s = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], 1)
    k = (s * s).sum(1)[:, None] * T[None, :] - (s @ T)[:, None] * s
    return np.linalg.cond(k.T @ k)


def rot_flow(cam, dw, w=W, h=H):
    """max |B dw| over the image, normalised units ([BH] eq. 8)."""
    x, y = ref.grid(w, h, cam)
    a, b, c = dw
    return np.hypot(x * y * a - (1 + x * x) * b + y * c, (1 + y * y) * a - x * y * b - x * c).max()


def check_sweep(ctx, w, h, fx, cx, cy, methods=GENERAL):
    cam = flowmotion.Camera(fx, fx, cx, cy)
    x, y = ref.grid(w, h, cam)
    s_max = np.sqrt(x * x + y * y + 1).max()
    with ctx.plan(w, h, cam) as plan:
        for k, (T, omega) in enumerate(MOTIONS):
            flow = field(cam, T, omega, k, w, h)
            T = ref.unit(T)
            flow_max = np.abs(flow).max() / fx
            cond = rotation_condition(cam, T, w, h)
            for method in methods:
                m = plan.estimate(flow, method=method)
                what = f"{method}, principal point ({cx}, {cy}), T {np.round(T, 3)}"
                err = ref.angle(m.T, T)
                assert np.degrees(err) < 0.1, what
                # Omega judged by the flow it makes (normalised units). Two
                # sources of error: a T error err changes the translational
                # flow (1/Z) A T by up to err |s| / Zmin (s = (x, y, 1),
                # Zmin = 2), which the rotation may absorb; and Omega solves
                # H Omega = b ([BH] eq. 74) from sums with float32 rounding
                # (relative FLT_EPSILON), which the solve amplifies by cond(H)
                # (1e6-1e7 for the far principal points). Measured: at most
                # 0.07 of the second term. At the wrong minima the rotational
                # flow was off by 5-10 times the whole flow.
                drot = rot_flow(cam, np.asarray(m.omega) - omega, w, h)
                bound = err * s_max / 2.0 + cond * FLT_EPS * flow_max
                assert drot <= bound, what
                if method in ("bh-general", "bh-ml2"):
                    assert m.converged, what


@pytest.mark.parametrize("cx, cy", CENTRES)
def test_best_minimum_for_any_principal_point(ctx, cx, cy):
    check_sweep(ctx, W, H, FX, cx, cy)


@pytest.mark.parametrize("cx, cy", [(159.5, 119.5), (2000.0, 119.5), (159.5, -1500.0)])
def test_best_minimum_320x240(ctx, cx, cy):
    """The issue's second case: 320 x 240, fx 277, cx 2000."""
    check_sweep(ctx, 320, 240, 277.0, cx, cy, ["bh-general", "bh-ml2", "subspace-optimized"])


def test_the_search_prefers_the_smaller_residual(ctx):
    """The case of the issue: the estimate's residual is not larger than the
    true motion's (up to the float32 floor of the flow)."""
    cam = flowmotion.Camera(FX, FX, 500.0, 23.5)
    flow = field(cam, (-0.1, 1.0, 0.02), (0.002, -0.001, 0.003), 2)
    with ctx.plan(W, H, cam) as plan:
        true = plan.rotation_given(flow, ref.unit((-0.1, 1.0, 0.02)))
        for method in ("bh-general", "bh-ml2"):
            m = plan.estimate(flow, method=method)
            got = plan.rotation_given(flow, m.T)
            # the float32 flow leaves a residual floor of ~(1e-7 |u|)^2
            floor = (1e-7 * np.abs(flow).max() / FX) ** 2
            assert got.residual <= true.residual + 100 * floor, method
