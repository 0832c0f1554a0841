"""Robust estimation ([BH]/[EB] estimators with an LMedS start over tiles
and IRLS) on scenes where a quarter of the image moves on its own."""
import numpy as np
import pytest

import flowmotion
import reference as ref


def scene_with_mover(rng, noise=0.1, size=(320, 240), rel_noise=None):
    """320 x 240 (or size), 60 degree camera; camera T 27 deg off-axis and
    rotating; the top-left quarter moves with its own (T2, Omega2) at half
    the depth. Gaussian noise of sd noise px, or rel_noise times the rms
    flow."""
    w, h = size
    cam = flowmotion.Camera.from_fov(w, h, 60)
    T = ref.unit((0.4, -0.1, 0.9))
    omega = np.array([0.002, -0.001, 0.003])
    depth = ref.random_depth(rng, w, h, 2, 10)
    flow = ref.motion_field(w, h, cam, T, omega, depth)
    other = ref.motion_field(w, h, cam, ref.unit((-0.8, 0.3, 0.5)), (-0.01, 0.01, 0.0),
                             depth * 0.5)
    mover = np.zeros((h, w), bool)
    mover[: h // 2, : w // 2] = True
    flow[mover] = other[mover]
    if rel_noise is not None:
        noise = rel_noise * np.sqrt(np.mean(flow ** 2))
    flow = flow + rng.normal(0, noise, flow.shape)
    return flow.astype(np.float32), cam, T, omega, mover


@pytest.mark.parametrize("method", ["bh-general", "bh-ml2", "subspace-whitened",
                                    "subspace-optimized"])
@pytest.mark.parametrize("loss", ["cauchy", "huber", "tukey"])
def test_robust_ignores_a_quarter_moving_on_its_own(ctx, rng, method, loss):
    flow, cam, T, omega, mover = scene_with_mover(rng)
    with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
        plain = plan.estimate(flow, method=method)
        robust = plan.estimate(flow, method=method, robust=loss)
    plain_err = np.degrees(ref.angle(plain.T, T))
    robust_err = np.degrees(ref.angle(robust.T, T))
    print(f"{method} {loss}: plain {plain_err:.2f} deg, robust {robust_err:.3f} deg")
    assert plain_err > 10  # least squares is far off
    assert robust_err < 1.0
    np.testing.assert_allclose(robust.omega, omega, atol=2e-4)
    wts = robust.weights
    assert wts.shape == mover.shape and wts.dtype == np.float32
    assert np.all((wts >= 0) & (wts <= 1))
    assert wts[mover].mean() < 0.05 and wts[~mover].mean() > 0.8


@pytest.mark.parametrize("method", ["subspace-whitened", "subspace-optimized",
                                    "subspace-unbiased", "subspace-dithered"])
def test_robust_subspace_huber_keeps_the_tukey_rejections(ctx, rng, method):
    """The subspace family reweights the constraint vectors; for Huber the
    constraints of the Tukey pass's rejections stay rejected (Huber alone was
    pulled 40-95 deg away by the mover's large tau), and the pixel-level
    parts use the pixels of the kept constraints."""
    flow, cam, T, omega, mover = scene_with_mover(rng)
    with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
        m = plan.estimate(flow, method=method, robust="huber")
    assert np.degrees(ref.angle(m.T, T)) < 1.0
    np.testing.assert_allclose(m.omega, omega, atol=5e-4)
    assert m.weights[mover].mean() < 0.05 and m.weights[~mover].mean() > 0.8
    assert 0 < m.T_sigma_deg < 1.0


def test_non_redescending_losses_keep_tukeys_rejections(ctx, rng):
    """Huber's and Cauchy's weights never reach zero: alone, with a quarter
    of the image moving on its own, they drift back towards least squares
    (Cauchy was 27.7 degrees off in issue 11). They run after a Tukey pass
    from the least-median start, on the pixels Tukey kept, so the mover stays
    out (weight 0) and T stays within 1 degree for every method."""
    flow, cam, T, omega, mover = scene_with_mover(rng)
    with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
        for loss in ("cauchy", "huber"):
            m = plan.estimate(flow, method="bh-general", robust=loss)
            assert m.weights[mover].max() < 0.05
            assert np.degrees(ref.angle(m.T, T)) < 1.0


def test_robust_on_clean_data_is_exact(ctx, rng):
    w, h = 160, 120
    cam = flowmotion.Camera(150, 170, 70, 50)
    T = ref.unit((0.5, -0.3, 1.0))
    omega = (0.003, -0.002, 0.004)
    flow = ref.motion_field(w, h, cam, T, omega, ref.random_depth(rng, w, h)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow, method="bh-general", robust="cauchy")
    assert ref.angle(m.T, T) < 1e-4
    np.testing.assert_allclose(m.omega, omega, atol=1e-6)


def test_robust_bad_arguments(ctx, rng):
    flow, cam, *_ = scene_with_mover(rng)
    with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
        with pytest.raises(ValueError, match="robust must be"):
            plan.estimate(flow, method="bh-general", robust="l1")
        with pytest.raises(ValueError, match="robust by construction"):
            plan.estimate(flow, method="auto", robust="cauchy")
        with pytest.raises(flowmotion.NoValidPixelsError):
            plan.estimate(np.full_like(flow, np.nan), method="bh-general", robust="tukey")
    m = flowmotion.estimate(flow, cam, method="bh-general", robust="tukey")
    assert m.weights is not None


@pytest.mark.parametrize("method", ["bh-general", "bh-ml2"])
def test_yosemite_frames_to_motion_without_ground_truth(ctx, yosemite, method):
    """Frames yos09 -> yos10 -> our Horn-Schunck flow -> robust estimate on
    the full frame (clouds included, no mask, no crop): within 1.5 degrees of
    the estimate from the ground-truth flow on the ground pixels."""
    from flowmotion import flow as hs
    from conftest import YOSEMITE

    gt, mask, cam = yosemite
    f0 = read_pgm(YOSEMITE / "frames" / "yos09.pgm")
    f1 = read_pgm(YOSEMITE / "frames" / "yos10.pgm")
    est = hs.horn_schunck(f0, f1, context=ctx)
    h, w = gt.shape[:2]
    with ctx.plan(w, h, cam) as plan:
        ref_T = plan.estimate(gt, method="bh-general", mask=mask).T
        plain = plan.estimate(est, method=method)
        robust = plan.estimate(est, method=method, robust="tukey")
    plain_deg = np.degrees(ref.angle(plain.T, ref_T))
    robust_deg = np.degrees(ref.angle(robust.T, ref_T))
    print(f"{method}: plain {plain_deg:.2f} deg, robust {robust_deg:.2f} deg")
    assert plain_deg > 5
    assert robust_deg < 1.5
    # the clouds (top rows) are mostly rejected, the ground mostly kept
    assert robust.weights[:60].mean() < robust.weights[mask].mean()


def read_pgm(path):
    """Binary PGM (P5), 8-bit: the frames of ../shared/data/yosemite."""
    data = path.read_bytes()
    parts = data.split(maxsplit=4)
    assert parts[0] == b"P5"
    w, h = int(parts[1]), int(parts[2])
    return np.frombuffer(parts[4][: w * h], np.uint8).reshape(h, w).astype(np.float32)


@pytest.mark.parametrize("loss", ["cauchy", "huber", "tukey"])
def test_noise_free_field_keeps_every_pixel(ctx, rng, loss):
    """On noise-free flow the residuals are float32 rounding (~1e-7 of the
    flow), so the robust scale has a floor relative to the flow's magnitude
    (robust.c): without it the scale came from the rounding itself and the
    IRLS rejected many good pixels. Every loss keeps (nearly) every pixel at
    full weight and the answer is exact to the rounding."""
    w, h = 96, 72
    cam = flowmotion.Camera(110, 110, 47.5, 35.5)
    depth = ref.random_depth(rng, w, h)
    T = ref.unit((0.3, -0.2, 0.9))
    omega = (0.004, -0.003, 0.006)
    Tl = ref.unit((1.0, 0.2, 0.1))
    cases = [("bh-general", T, omega), ("bh-ml2", T, omega), ("bh-translation", Tl, (0, 0, 0)),
             ("bh-lagrange", Tl, (0, 0, 0)), ("bh-rotation", (0, 0, 0), omega)]
    with ctx.plan(w, h, cam) as plan:
        for method, Tt, om in cases:
            flow = ref.motion_field(w, h, cam, Tt, om, depth).astype(np.float32)
            m = plan.estimate(flow, method=method, robust=loss)
            kept = np.mean(m.weights > 0.99)
            assert kept > 0.999, (method, kept)
            if method != "bh-rotation":
                assert ref.angle(m.T, Tt) < 1e-5, method
            np.testing.assert_allclose(m.omega, om, atol=1e-7)


@pytest.mark.parametrize("method", ["bh-translation", "bh-lagrange", "bh-translation-wz"])
def test_robust_translation_methods_ignore_a_quarter_mover(ctx, rng, method):
    """The translation-only methods are robust too (issue 11 item 4; they
    were refused before): LMedS from summed tile moments, IRLS with Omega = 0,
    every loss within 1 degree with a quarter of the image moving on its own
    at 2% noise."""
    w, h = 160, 120
    cam = flowmotion.Camera.from_fov(w, h, 60)
    T = ref.unit((0.4, -0.1, 0.9))
    depth = ref.random_depth(rng, w, h, 2, 10)
    flow = ref.motion_field(w, h, cam, T, (0, 0, 0), depth)
    other = ref.motion_field(w, h, cam, ref.unit((-0.8, 0.3, 0.5)), (0, 0, 0), depth * 0.5)
    mover = np.zeros((h, w), bool)
    mover[: h // 2, : w // 2] = True
    flow[mover] = other[mover]
    flow = (flow + rng.normal(0, 0.02 * np.sqrt(np.mean(flow ** 2)), flow.shape))
    flow = flow.astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        plain = plan.estimate(flow, method=method)
        assert np.degrees(ref.angle(plain.T, T)) > 5
        for loss in ("cauchy", "huber", "tukey"):
            m = plan.estimate(flow, method=method, robust=loss)
            err = np.degrees(ref.angle(m.T, T))
            assert err < 1.0, (loss, err)
            assert m.model == "translation" and m.weights[mover].mean() < 0.05


def test_robust_weights_are_zero_at_invalid_pixels(ctx, rng):
    """Motion.weights is 0 at every NaN or masked pixel, for every method and
    loss. The subspace family gave each pixel its nearest patch's verdict, so
    a NaN pixel between the patches got weight 1 (found by fuzz_api)."""
    w, h = 64, 48
    cam = flowmotion.Camera(60, 60, 31.5, 23.5)
    T = ref.unit((0.3, -0.2, 1.0))
    flow = ref.motion_field(w, h, cam, T, (0.003, -0.002, 0.004),
                            ref.random_depth(rng, w, h)).astype(np.float32)
    flow += rng.normal(0, 0.02, flow.shape).astype(np.float32)
    bad = rng.random((h, w)) < 0.004
    flow[bad] = np.nan
    mask = np.ones((h, w), np.uint8)
    mask[20:28, 10:30] = 0
    invalid = bad | (mask == 0)
    with ctx.plan(w, h, cam) as plan:
        for method in flowmotion.METHODS:
            for loss in ((None,) if method == "auto" else ("tukey", "cauchy", "huber")):
                m = plan.estimate(flow, method=method, robust=loss, mask=mask)
                assert m.weights is not None, (method, loss)
                assert np.all(np.asarray(m.weights)[invalid] == 0), (method, loss)


@pytest.mark.parametrize("loss", ["tukey", "cauchy"])
def test_robust_ml2_does_not_inherit_the_ml_ab_bias(ctx, loss):
    """64 x 64, FOV 30, T 30 deg off the axis, 5% Gaussian noise: the IRLS
    behind every robust general-motion estimate fits ML_ab, 12 deg off here
    (its noise bias); bh-ml2 on the pixels that fit picked out was 1.32 deg
    off (rms, Tukey; 20 trials) at T_sigma 0.35, most trials outside the 95%
    cone. With the pixels reselected by bh-ml2's own residuals (robust.c,
    fm__robust_reselect) its rms error is within 25% of plain bh-ml2's
    (measured 0.36-0.37 against 0.33) and its T_sigma honest (0.36-0.37)."""
    from flowmotion import synth
    a = np.radians(30.0)
    sc = synth.scene(64, 64, fov=30, T=(-np.sin(a), 0.0, np.cos(a)), omega=(-0.05, 0.0, -0.1),
                     depth="uniform:2:4", rho=0.05, rng=7)
    fields = sc.trials(20, np.random.default_rng(1))
    errs = {None: [], loss: []}
    sds = []
    with ctx.plan(64, 64, sc.camera) as plan:
        for f in fields:
            for rob in errs:
                r = plan.estimate(f, method="bh-ml2", robust=rob)
                errs[rob].append(np.degrees(ref.angle(r.T, sc.T)))
                if rob:
                    sds.append(r.T_sigma_deg)
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errs.items()}
    sd = float(np.sqrt(np.mean(np.square(sds))))
    assert rms[loss] <= 1.25 * rms[None], (rms, sd)
    assert rms[loss] <= 1.5 * sd, (rms, sd)
