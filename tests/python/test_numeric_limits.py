"""Issue 10, sections 7 and 8: what the float32 kernels cannot represent is
refused with a message that names the input and the range, instead of a
confident wrong answer.

* Cameras (fm_plan_create): normalised coordinates |x|, |y| <= 1024 at the
  image's corners (float32 flow keeps the model's degree-0 terms apart from
  its degree-2 ones only to ~2^-20 ~ 8 FLT_EPSILON there), and viewing
  directions spanning >= 2^-10 rad from the image's central direction (the
  quadratic terms ~r^2 of the flow then stay >= 8 FLT_EPSILON). Before, fx =
  1e-6 px and fx = 1e6 px returned success 57-120 degrees off.
* depth(): |T| in [1e-150, 1e150] (T = 1e200 (1, 1, 1) overflowed |T| to inf
  and gave NaN everywhere) and a rotational flow below 1e9 px (Omega = 1e39
  gave 0 or NaN everywhere), as rotation_given refuses a T it cannot
  normalise.
* A field smaller than the default 7 x 7 mask: the message names the field
  and the mask and says which mask_size fits.
"""
import math

import numpy as np
import pytest

import flowmotion
import reference as ref
from flowmotion.errors import InvalidArgumentError

W, H, CX, CY = 64, 48, 31.5, 23.5
T_TRUE = ref.unit((0.44897, -0.24943, 0.85803))
OMEGA = np.array([0.002, -0.001, 0.003])
# the corner farthest from the centre, in pixels from the principal point
CORNER = math.hypot(W - 1 - CX, H - 1 - CY)
FX_WIDEST = (W - 1 - CX) / 1024.0                 # |x| = 1024 at the edge
FX_NARROWEST = CORNER / math.tan(2.0 ** -10)      # spread = 2^-10 rad


def flow_for(cam):
    depth = ref.random_depth(np.random.default_rng(1), W, H, 2.0, 10.0)
    return ref.motion_field(W, H, cam, T_TRUE, OMEGA, depth).astype(np.float32)


@pytest.mark.parametrize("fx, what", [(1e-6, "normalised"), (1e-3, "normalised"),
                                      (FX_WIDEST * (1 - 1e-9), "normalised"),
                                      (FX_NARROWEST * (1 + 1e-9), "spans"),
                                      (1e6, "spans"), (1e30, "spans")])
def test_camera_outside_the_range_is_refused(ctx, fx, what):
    cam = flowmotion.Camera(fx, fx, CX, CY)
    with pytest.raises(InvalidArgumentError) as e:
        ctx.plan(W, H, cam)
    msg = str(e.value)
    assert f"camera fx={fx:g}" in msg and "64 x 48 image" in msg and what in msg
    assert ("1024" in msg) if what == "normalised" else ("0.000976562 rad" in msg)
    assert e.value.code == 2  # FM_ERR_INVALID_ARGUMENT


@pytest.mark.parametrize("fx", [FX_WIDEST, FX_WIDEST * 3, 55.4, FX_NARROWEST / 3,
                                FX_NARROWEST * (1 - 1e-9)])
def test_camera_inside_the_range_works(ctx, fx):
    """At and near both edges the plan is made and every general-motion
    method answers with finite numbers (how well is the field's business:
    the condition and the flags)."""
    cam = flowmotion.Camera(fx, fx, CX, CY)
    flow = flow_for(cam)
    with ctx.plan(W, H, cam) as plan:
        for method in ("bh-general", "bh-ml2", "subspace-whitened", "subspace-optimized"):
            m = plan.estimate(flow, method=method)
            assert np.all(np.isfinite(m.T)) and np.all(np.isfinite(m.omega)), method


def test_off_centre_and_anisotropic_cameras_are_judged_per_axis(ctx):
    # the principal point far outside: |x| = 500 / 0.4 = 1250 > 1024
    with pytest.raises(InvalidArgumentError, match=r"\|x\| = 1\.25e\+03"):
        ctx.plan(W, H, flowmotion.Camera(0.4, 50.0, 500.0, CY))
    # the same point with fy tiny: |y| too large
    with pytest.raises(InvalidArgumentError, match=r"\|y\| = "):
        ctx.plan(W, H, flowmotion.Camera(50.0, 0.01, CX, CY))
    # far outside but within range: the plan is made (test_principal_point)
    ctx.plan(W, H, flowmotion.Camera(55.4, 55.4, 600.0, CY)).close()


def test_depth_refuses_what_it_cannot_represent(ctx):
    cam = flowmotion.Camera(55.4, 55.4, CX, CY)
    flow = flow_for(cam)
    with ctx.plan(W, H, cam) as plan:
        m = plan.estimate(flow, method="bh-ml2")
        z = plan.depth(flow, m)
        assert np.isfinite(z).mean() > 0.99
        cases = [(1e200 * np.ones(3), m.omega, r"\|T\| = inf"),
                 (1e-200 * np.ones(3), m.omega, r"\|T\| = 0"),
                 (m.T, np.array([1e39, 0.0, 0.0]), r"Omega = \(1e\+39, 0, 0\)"),
                 (m.T, np.array([0.0, 0.0, 1e8]), "beyond the 1e9")]
        for T, omega, match in cases:
            bad = flowmotion.Motion(T=T, omega=omega, eigenvalues=m.eigenvalues,
                                    eigenvectors=m.eigenvectors, condition=1.0, residual=0.0,
                                    n_valid=m.n_valid, method="given", flags=m.flags)
            with pytest.raises(InvalidArgumentError, match=match):
                plan.depth(flow, bad)
        # a T of any moderate length gives the depth of its direction
        scaled = flowmotion.Motion(T=1e100 * m.T, omega=m.omega, eigenvalues=m.eigenvalues,
                                   eigenvectors=m.eigenvectors, condition=1.0, residual=0.0,
                                   n_valid=m.n_valid, method="given", flags=m.flags)
        np.testing.assert_array_equal(plan.depth(flow, scaled), z)
        # rotation_given: the same range for T
        with pytest.raises(InvalidArgumentError, match=r"\|T\| = inf"):
            plan.rotation_given(flow, 1e200 * np.ones(3))


@pytest.mark.parametrize("h, fits", [(5, "from 3 to 5"), (6, "from 3 to 5"), (4, "from 3 to 3"),
                                     (3, "from 3 to 3")])
def test_small_field_message_names_the_field_and_the_mask(ctx, h, fits):
    cam = flowmotion.Camera(55.4, 55.4, 31.5, (h - 1) / 2)
    with pytest.raises(InvalidArgumentError) as e:
        ctx.plan(64, h, cam)
    msg = str(e.value)
    assert f"the 64 x {h} field is too small" in msg
    assert "default 7 x 7 mask" in msg and f"set option mask_size to an odd value {fits}" in msg
    assert "larger than" not in msg
    # following the advice works
    ctx.plan(64, h, cam, mask_size=int(fits.split()[-1])).close()


def test_small_field_message_for_a_separable_mask(ctx):
    cam = flowmotion.Camera(55.4, 55.4, 31.5, 1.5)
    with pytest.raises(InvalidArgumentError, match="set option separable to 0 and mask_size to 3"):
        ctx.plan(64, 4, cam, separable=True, mask_size=5)
    with pytest.raises(InvalidArgumentError, match=r"the 64 x 4 field .* 9 x 9 mask"):
        ctx.plan(64, 4, cam, mask_size=9)
