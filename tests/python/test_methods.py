"""The estimators of issue 3 against known truth: noise-free general
motion, the Earnshaw & Blostein simulation (section 4.1) and the Yosemite
ground truth."""
import pathlib
import subprocess

import numpy as np
import pytest

import flowmotion
import reference as ref
from conftest import CAMERAS

GENERAL = ["subspace-biased", "subspace-unbiased", "subspace-whitened", "subspace-optimized",
           "bh-general", "bh-ml2"]


@pytest.mark.parametrize("w,h,cam", CAMERAS)
@pytest.mark.parametrize("method", GENERAL)
def test_noise_free_general_motion(ctx, rng, w, h, cam, method):
    # T 32 degrees off the optical axis, non-zero rotation, random depth
    T = ref.unit((0.5, -0.3, 1.0))
    assert np.degrees(ref.angle(T, (0, 0, 1))) > 25
    omega = np.array([0.003, -0.002, 0.004])
    depth = ref.random_depth(rng, w, h, 2.0, 10.0)
    flow = ref.motion_field(w, h, cam, T, omega, depth).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method=method)
        assert ref.angle(m.T, T) < 1e-4
        np.testing.assert_allclose(m.omega, omega, rtol=0, atol=1e-6)
        assert m.has_translation and m.has_rotation
        if method.startswith("subspace"):
            assert m.n_constraints == ((w - 7) // 8 + 1) * ((h - 7) // 8 + 1)
        # depth (eq. 15) is ill-conditioned at the focus of expansion, where
        # A T -> 0: compare away from it (|A T| > 0.02, a few pixels)
        z = plan.depth(flow, m)
        x, y = ref.grid(w, h, cam)
        far = np.hypot(-T[0] + x * T[2], -T[1] + y * T[2]) > 0.02
        assert np.all(np.isfinite(z[far]))
        np.testing.assert_allclose(z[far], depth[far], rtol=1e-2)


@pytest.mark.parametrize("separable,k,S", [(True, 7, 8), (False, 5, 1), (True, 9, 4)])
def test_mask_variants_annihilate_rotation(ctx, rng, separable, k, S):
    w, h, cam = CAMERAS[1]
    T = ref.unit((-0.4, 0.2, 0.9))
    omega = (0.01, 0.004, -0.006)
    flow = ref.motion_field(w, h, cam, T, omega, ref.random_depth(rng, w, h)).astype(np.float32)
    with ctx.plan(w, h, cam, separable=separable, mask_size=k, spacing=S) as plan:
        m = plan.estimate(flow, method="subspace-biased")
    assert ref.angle(m.T, T) < 1e-4
    # with exact data the smallest eigenvalue of D vanishes (tau . T = 0)
    assert m.eigenvalues[0] < 1e-6 * m.eigenvalues[2]


@pytest.mark.parametrize("method", ["bh-lagrange", "bh-translation-wz", "bh-translation-uv"])
def test_translation_variants(ctx, rng, method):
    w, h, cam = CAMERAS[1]
    T = ref.unit((0.3, 0.2, 1.0))
    flow = ref.motion_field(w, h, cam, T, (0, 0, 0), ref.random_depth(rng, w, h))
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow.astype(np.float32), method=method)
    assert ref.angle(m.T, T) < 1e-5


def test_axis_dependence_of_constrained_variants(ctx, rng):
    """[BH] 3.3: W = 1 and U^2 + V^2 = 1 depend on the axes; with noise and
    T far off-axis they differ from the |T| = 1 solution."""
    w, h, cam = CAMERAS[0]
    T = ref.unit((1.0, 0.1, 0.2))
    flow = ref.motion_field(w, h, cam, T, (0, 0, 0), ref.random_depth(rng, w, h))
    flow = (flow + rng.normal(0, 0.3, flow.shape)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        base = plan.estimate(flow, method="bh-translation")
        wz = plan.estimate(flow, method="bh-translation-wz")
        uv = plan.estimate(flow, method="bh-translation-uv")
    assert ref.angle(wz.T, base.T) > 1e-4
    assert ref.angle(uv.T, base.T) > 1e-6
    # none is worse than a couple of degrees here
    for m in (base, wz, uv):
        assert np.degrees(ref.angle(m.T, T)) < 5


def test_rotation_given_and_depth(ctx, rng):
    w, h, cam = CAMERAS[1]
    T = ref.unit((0.2, -0.5, 0.8))
    omega = np.array([-0.002, 0.001, 0.003])
    depth = ref.random_depth(rng, w, h)
    flow = ref.motion_field(w, h, cam, T, omega, depth).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.rotation_given(flow, 3 * T)  # any length
        np.testing.assert_allclose(m.T, T, atol=1e-12)
        np.testing.assert_allclose(m.omega, omega, atol=1e-7)
        assert m.residual < 1e-12
        z = plan.depth(flow, m)
        np.testing.assert_allclose(z, depth, rtol=1e-3)
        with pytest.raises(ValueError, match="non-zero"):
            plan.rotation_given(flow, (0, 0, 0))
        with pytest.raises(ValueError, match=r"shape \(3,\)"):
            plan.rotation_given(flow, (0, 1))


def test_bad_options(ctx):
    cam = CAMERAS[0][2]
    for opts, words in [({"spacing": 0}, "spacing"), ({"mask_size": 6}, "odd"),
                        ({"mask_size": 3, "separable": True}, "separable"),
                        ({"mask_size": 99}, "mask_size"), ({"max_iterations": 0}, "max_iter"),
                        ({"sigma_n": float("nan")}, "sigma_n")]:
        with pytest.raises(ValueError, match=words):
            ctx.plan(64, 48, cam, **opts)
    with pytest.raises(TypeError):
        ctx.plan(64, 48, cam, spacing=2.5)


def test_too_few_constraints(ctx, rng):
    w, h, cam = CAMERAS[0]
    flow = rng.normal(0, 1, (h, w, 2)).astype(np.float32)
    flow[::6, ::6] = np.nan  # every 7 x 7 patch holds an invalid pixel
    with ctx.plan(w, h, cam) as plan:
        with pytest.raises(flowmotion.TooFewConstraintsError, match="constraint"):
            plan.estimate(flow, method="subspace-whitened")


def test_zero_flow_is_degenerate_for_every_translation_method(ctx):
    w, h, cam = CAMERAS[0]
    with ctx.plan(w, h, cam) as plan:
        for method in flowmotion.METHODS:
            if method in ("bh-rotation", "auto"):
                continue
            with pytest.raises(flowmotion.DegenerateError):
                plan.estimate(np.zeros((h, w, 2), np.float32), method=method)
        # auto chooses the model "none" instead
        m = plan.estimate(np.zeros((h, w, 2), np.float32), method="auto")
        assert m.model == "none" and not m.has_translation and not m.converged


def test_dithering_is_seeded_and_deterministic(ctx, rng):
    w, h, cam = CAMERAS[0]
    T = ref.unit((0.3, 0.1, 1))
    flow = ref.motion_field(w, h, cam, T, (0.001, 0, 0.002), ref.random_depth(rng, w, h))
    flow = (flow + rng.normal(0, 0.05, flow.shape)).astype(np.float32)
    with ctx.plan(w, h, cam, seed=1) as p1, ctx.plan(w, h, cam, seed=2) as p2:
        a = p1.estimate(flow, method="subspace-dithered")
        b = p1.estimate(flow, method="subspace-dithered")
        c = p2.estimate(flow, method="subspace-dithered")
    np.testing.assert_array_equal(a.T, b.T)
    assert not np.array_equal(a.T, c.T)
    assert a.sigma_n > 0


def earnshaw_trials(ctx, methods, trials, noise, seed=4):
    """[EB] section 4.1: 64 x 64 pixels, f = 160 px, T ~ (-10, 0, 20),
    Omega = (-0.05, 0, -0.1), 7 x 7 mask, S = 8, Gaussian noise of `noise`
    times the mean flow length. The paper does not give its depths; we draw
    each pixel's depth uniformly from [2, 4] (in units of |T|)."""
    rng = np.random.default_rng(seed)
    cam = flowmotion.Camera(160, 160, 31.5, 31.5)
    T = ref.unit((-10, 0, 20))
    omega = (-0.05, 0.0, -0.1)
    out = {m: [] for m in methods}
    swaps = 0
    with ctx.plan(64, 64, cam, spacing=8, mask_size=7) as plan:
        for _ in range(trials):
            f = ref.motion_field(64, 64, cam, T, omega, rng.uniform(2, 4, (64, 64)))
            sigma = noise * np.mean(np.hypot(f[..., 0], f[..., 1]))
            f = (f + rng.normal(0, sigma, f.shape)).astype(np.float32)
            for m in methods:
                r = plan.estimate(f, method=m)
                out[m].append(r.T)
                swaps += r.swapped
    errors = {}
    for m, Ts in out.items():
        mean = np.mean(Ts, axis=0)
        errors[m] = float(np.linalg.norm(mean / np.linalg.norm(mean) - T))
    return errors, swaps


def test_earnshaw_blostein_bias(ctx):
    """The "Error" column of [EB] Table 1 at 5% noise, 200 trials: the biased
    mean is pulled towards the optical axis, whitening and the optimised
    search remove most of it."""
    errors, _ = earnshaw_trials(ctx, ["subspace-biased", "subspace-whitened",
                                      "subspace-optimized"], trials=200, noise=0.05)
    print(errors)
    assert errors["subspace-biased"] > 0.1
    assert errors["subspace-whitened"] < 0.02
    assert errors["subspace-optimized"] < 0.005


YOS_T = np.array([-0.0046, -0.1721, 0.9851])
YOS_OMEGA = np.array([1.4e-5, 1.77e-3, 3.07e-4])


@pytest.mark.parametrize("method", ["bh-general", "bh-ml2", "subspace-optimized"])
def test_yosemite_ground_truth(ctx, yosemite, method):
    flow, mask, cam = yosemite
    h, w = flow.shape[:2]
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method=method, mask=mask)
    assert np.degrees(ref.angle(m.T, YOS_T)) < 0.5
    np.testing.assert_allclose(m.omega, YOS_OMEGA, rtol=0, atol=2e-5)
    assert m.n_valid == mask.sum()


ESTIMATE_RAW = pathlib.Path(__file__).resolve().parents[2] / "build" / "fm_estimate_raw"


@pytest.mark.parametrize("method", flowmotion.METHODS)
def test_c_and_python_agree(ctx, rng, tmp_path, method):
    """The C API (examples/estimate_raw.c, built by CMake) and the Python
    binding give the same answer for the same field."""
    if not ESTIMATE_RAW.exists():
        pytest.skip("build/fm_estimate_raw not built (run scripts/setup.sh)")
    w, h, cam = CAMERAS[1]
    T = ref.unit((0.4, -0.3, 0.9))
    flow = ref.motion_field(w, h, cam, T, (0.002, -0.001, 0.003), ref.random_depth(rng, w, h))
    flow = (flow + rng.normal(0, 0.05, flow.shape)).astype(np.float32)
    raw = tmp_path / "flow.raw"
    flow.astype("<f4").tofile(raw)
    out = subprocess.run([str(ESTIMATE_RAW), str(w), str(h), repr(cam.fx), repr(cam.fy),
                          repr(cam.cx), repr(cam.cy), method, str(raw)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    vals = {line.split()[0]: [float(v) for v in line.split()[1:]]
            for line in out.stdout.splitlines()}
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method=method)
    np.testing.assert_allclose(vals["T"], m.T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(vals["omega"], m.omega, rtol=0, atol=1e-11)
    assert int(vals["n_valid"][0]) == m.n_valid
