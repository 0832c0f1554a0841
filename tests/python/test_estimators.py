"""bh-translation and bh-rotation against known truth and the float64
reference model (tests/python/reference.py)."""
import numpy as np
import pytest

import flowmotion
import reference as ref
from conftest import CAMERAS

TRANSLATIONS = [(0, 0, 1), (-0.4, 0.1, 0.9), (1, 0.2, 0.3), (0.2, -0.9, -0.5)]
ROTATIONS = [(0.01, -0.02, 0.005), (-0.001, 0.0003, 0.02), (0, 0, -0.01)]


@pytest.mark.parametrize("w,h,cam", CAMERAS)
@pytest.mark.parametrize("T", TRANSLATIONS)
def test_pure_translation_recovered(ctx, rng, w, h, cam, T):
    T = ref.unit(T)
    depth = ref.random_depth(rng, w, h, 1.0, 6.0)
    flow = ref.motion_field(w, h, cam, T, (0, 0, 0), depth).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-translation")
        assert ref.angle(m.T, T) < 1e-5  # rad; the flow is float32
        assert np.dot(m.T, T) > 0  # positive-depth sign
        assert m.has_translation and not m.has_rotation
        assert m.n_valid == w * h
        # the eigenvalues agree with the float64 reference of the same input
        _, vals = ref.bh_translation(*ref.normalised(flow, cam))
        np.testing.assert_allclose(m.eigenvalues[1:], vals[1:], rtol=1e-6)
        assert abs(m.eigenvalues[0] - vals[0]) <= 1e-6 * vals[2]
        # relative depth of eq. 34 equals the true depth (T is unit)
        # (undefined only at the focus of expansion, when it falls on a pixel)
        z = plan.depth(flow, m)
        ok = np.isfinite(z)
        assert (~ok).sum() <= 1
        np.testing.assert_allclose(z[ok], depth[ok], rtol=2e-3)


@pytest.mark.parametrize("w,h,cam", CAMERAS)
@pytest.mark.parametrize("omega", ROTATIONS)
def test_pure_rotation_recovered(ctx, rng, w, h, cam, omega):
    depth = ref.random_depth(rng, w, h)
    flow = ref.motion_field(w, h, cam, (0, 0, 0), omega, depth).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-rotation")
    np.testing.assert_allclose(m.omega, omega, rtol=0, atol=1e-7)
    w_ref, _ = ref.bh_rotation(*ref.normalised(flow, cam))
    np.testing.assert_allclose(m.omega, w_ref, rtol=0, atol=1e-8)
    assert m.has_rotation and not m.has_translation
    assert np.all(m.T == 0)


def test_rotation_uses_only_valid_pixels(ctx, rng):
    """M of eq. 67 is summed over the valid pixels, not the full rectangle:
    an asymmetric mask still gives the exact rotation."""
    w, h, cam = CAMERAS[1]
    omega = (0.004, -0.003, 0.01)
    flow = ref.motion_field(w, h, cam, (0, 0, 0), omega, np.ones((h, w))).astype(np.float32)
    mask = np.zeros((h, w), bool)
    mask[: h // 3, w // 2:] = True
    flow[~mask] = np.float32(np.nan) * 0 + 7.0  # garbage outside the mask
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-rotation", mask=mask)
    assert m.n_valid == mask.sum()
    np.testing.assert_allclose(m.omega, omega, atol=1e-7)


def test_noisy_translation_matches_reference(ctx, rng):
    """With noise the estimate is not the truth, but it is the reference's
    estimate from the same float32 input."""
    w, h, cam = CAMERAS[1]
    T = ref.unit((0.3, -0.2, 0.9))
    flow = ref.motion_field(w, h, cam, T, (0, 0, 0), ref.random_depth(rng, w, h))
    flow = (flow + rng.normal(0, 0.2, flow.shape)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-translation")
    T_ref, vals = ref.bh_translation(*ref.normalised(flow, cam))
    assert ref.angle(m.T, T_ref) < 1e-6
    # G is summed from float32 products: each eigenvalue is good to a small
    # multiple of FLT_EPSILON of the largest one
    np.testing.assert_allclose(m.eigenvalues, vals, rtol=0, atol=1e-8 * vals[2])
    assert m.condition == pytest.approx(vals[2] / vals[0], rel=1e-3)
    assert m.residual == pytest.approx(vals[0] / (w * h), rel=1e-3)


def test_convenience_estimate_and_cached_plan(rng):
    w, h, cam = CAMERAS[0]
    T = ref.unit((0.1, 0.2, 1))
    flow = ref.motion_field(w, h, cam, T, (0, 0, 0), ref.random_depth(rng, w, h))
    m1 = flowmotion.estimate(flow, cam, method="bh-translation")  # float64 is converted
    m2 = flowmotion.estimate(flow.astype(np.float32), cam, method="bh-translation")
    np.testing.assert_array_equal(m1.T, m2.T)
    assert ref.angle(m1.T, T) < 1e-5
    assert "bh-translation" in repr(m1)
    # the default is auto: the pure translation recognised as such
    m0 = flowmotion.estimate(flow, cam)
    assert m0.method == "auto" and m0.model == "translation"
    assert ref.angle(m0.T, T) < 1e-5 and np.all(m0.omega == 0)


def test_opencv_convention():
    m = flowmotion.Motion(T=ref.unit((0, 0, 1)), omega=np.array([0.0, 0.01, 0.0]),
                          eigenvalues=np.zeros(3), eigenvectors=np.eye(3), condition=1.0,
                          residual=0.0, n_valid=1, method="bh-general")
    R, t = m.to_opencv()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(t, (0, 0, -1))
    # a point straight ahead: X' = -T - omega x X, over one frame R X ~ X - omega x X
    X = np.array([0.0, 0.0, 5.0])
    np.testing.assert_allclose(R @ X, X - np.cross(m.omega, X), atol=1e-3)
