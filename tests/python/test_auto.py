"""Method auto (the default): the model it chooses, the ambiguity it reports
on planar scenes in lateral motion, and its robustness."""
import numpy as np
import pytest

import flowmotion
from flowmotion import synth
import reference as ref
from test_robust import scene_with_mover


def test_default_method_is_auto(ctx, rng):
    w, h = 64, 48
    cam = flowmotion.Camera.from_fov(w, h, 50)
    T = ref.unit((0.2, -0.1, 1.0))
    omega = (0.002, -0.001, 0.003)
    flow = ref.motion_field(w, h, cam, T, omega, ref.random_depth(rng, w, h)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        for m in (plan.estimate(flow), flowmotion.estimate(flow, cam)):
            assert m.method == "auto" and m.model == "general"
            assert ref.angle(m.T, T) < 1e-5 and m.weights is not None
            assert m.T_sigma_deg >= 0 and m.cov.shape == (5, 5)
        rot = ref.motion_field(w, h, cam, (0, 0, 0), omega, np.ones((h, w))).astype(np.float32)
        m = plan.estimate(rot)
        assert m.model == "rotation" and not m.has_translation and m.T_sigma_deg == 0
        np.testing.assert_allclose(m.omega, omega, atol=1e-7)


def test_planar_lateral_motion_is_flagged_with_the_truth_listed(ctx):
    """A plane seen in lateral motion has two motions that explain its flow
    exactly ([BH] section 6's twin; Longuet-Higgins 1984): auto must say so
    (the ambiguous flag) and give the true motion as the answer or an
    alternative, in >= 95% of trials, for several fields of view."""
    rng = np.random.default_rng(3)
    w, h, trials = 64, 48, 12
    good = total = 0
    for fov in (30, 60, 90):
        cam = flowmotion.Camera.from_fov(w, h, fov)
        with ctx.plan(w, h, cam) as plan:
            for _ in range(trials):
                normal = ref.unit((rng.normal(0, 0.3), rng.normal(0, 0.3), 1.0))
                depth = synth.plane_depth(cam, w, h, normal, rng.uniform(3, 6))
                T = ref.unit((1.0, rng.normal(0, 0.2), rng.normal(0, 0.2)))
                omega = rng.normal(0, 0.002, 3)
                flow = ref.motion_field(w, h, cam, T, omega, depth)
                sd = 0.01 * np.sqrt(2 * np.mean(flow ** 2))  # 1% of the rms flow
                flow = (flow + rng.normal(0, sd, flow.shape)).astype(np.float32)
                m = plan.estimate(flow)
                found = any(c.has_translation and np.degrees(ref.angle(c.T, T)) < 5
                            for c in (m,) + m.alternatives)
                good += found and m.ambiguous
                total += 1
                assert all(isinstance(a, flowmotion.Motion) for a in m.alternatives)
                assert list(m.alternatives) == sorted(m.alternatives, key=lambda a: a.delta)
    assert good >= 0.95 * total, (good, total)


def test_robust_by_construction_and_quarter_mover(ctx, rng):
    """A quarter of the image moving on its own (2% noise): auto ignores it."""
    w, h = 160, 120
    flow, cam, T, omega, mover = scene_with_mover(rng, size=(w, h), rel_noise=0.02)
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(flow)
        assert m.model == "general" and np.degrees(ref.angle(m.T, T)) < 1.0
        assert m.weights[mover].mean() < 0.05
        with pytest.raises(ValueError, match="robust by construction"):
            plan.estimate(flow, robust="huber")


def test_yosemite_pair_09_10_full_frame(ctx):
    """Issue 11's done-when: frames 09 -> 10 -> horn_schunck (defaults) ->
    estimate (auto) on the full frame, sky included: within 0.6 degrees of
    the data README's T (measured 0.37), T_sigma_deg within a factor 3 of
    the actual error (measured 0.42)."""
    from conftest import YOSEMITE
    from flowmotion import flow as fmflow
    from flowmotion import io as fio
    f9, f10 = YOSEMITE / "frames" / "yos09.pgm", YOSEMITE / "frames" / "yos10.pgm"
    if not f9.exists() or not f10.exists():
        pytest.skip("../shared/data/yosemite/frames is not present")
    flow = fmflow.horn_schunck(fio.read_gray(f9), fio.read_gray(f10), context=ctx)
    cam = flowmotion.Camera(324.2, 324.2, 157.5, 125.5)
    with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
        m = plan.estimate(flow)
    err = np.degrees(ref.angle(m.T, (-0.0046, -0.1721, 0.9851)))
    print(f"Yosemite 09 -> 10, auto: {err:.3f} deg, T_sigma_deg {m.T_sigma_deg:.3f}")
    assert m.model == "general" and err <= 0.6
    assert err / 3 <= m.T_sigma_deg <= 3 * err


def _rms_errors_deg(plan, fields, T, methods):
    out = {}
    for m in methods:
        errs, sds = [], []
        for f in fields:
            r = plan.estimate(f, method=m)
            errs.append(np.degrees(ref.angle(r.T, T)))
            sds.append(r.T_sigma_deg)
        out[m] = (float(np.sqrt(np.mean(np.square(errs)))), float(np.sqrt(np.mean(np.square(sds)))))
    return out


def test_auto_on_axis_high_noise_matches_ml_ab(ctx):
    """Issue 11 item 1: T on the optical axis at 10% noise, where the ML_ab
    norm of bh-general ([BH] section 5) has the smaller error (its noise
    bias, which pulls T towards the axis, vanishes there) and ML_2 about 1.5x
    its rms: auto, choosing its refinement by the predicted mean squared
    error, must not lose to it by more than 10% (rms over 10 seeded trials;
    before the choice: 1.61x on these trials, 1.47x over the 30 of
    bench/results/README.md). Its 95% cone stays
    honest: the reported T_sigma_deg is not below the actual rms error."""
    sc = synth.scene(64, 64, fov=30, T=(0.0, 0.0, 1.0), omega=(-0.05, 0.0, -0.1),
                     depth="uniform:2:4", rho=0.1, rng=3)
    fields = sc.trials(10, np.random.default_rng(6))
    with ctx.plan(64, 64, sc.camera) as plan:
        r = _rms_errors_deg(plan, fields, sc.T, ("auto", "bh-general"))
    assert r["auto"][0] <= 1.10 * r["bh-general"][0], r
    assert r["auto"][1] >= r["auto"][0], r


def test_auto_off_axis_does_not_follow_the_ml_ab_bias(ctx):
    """T 10 degrees off the axis at 10% noise: bh-general's minimum is pulled
    about 4.5 degrees towards the axis (its first-order bias, b = -Hs^-1
    sigma^2 E^T Q T, libflowmotion/src/auto.c), so auto's predicted-MSE choice
    must keep ML_2 there: its error stays at the ML_2 level (~0.4 degrees),
    a fraction of bh-general's."""
    T = (-np.sin(np.radians(10.0)), 0.0, np.cos(np.radians(10.0)))
    sc = synth.scene(64, 64, fov=30, T=T, omega=(-0.05, 0.0, -0.1), depth="uniform:2:4",
                     rho=0.1, rng=3)
    fields = sc.trials(10, np.random.default_rng(5))
    with ctx.plan(64, 64, sc.camera) as plan:
        r = _rms_errors_deg(plan, fields, sc.T, ("auto", "bh-general", "bh-ml2"))
    assert r["bh-general"][0] > 3.0, r  # the bias this test is about
    assert r["auto"][0] < 0.25 * r["bh-general"][0], r
    assert r["auto"][0] <= 1.5 * r["bh-ml2"][0], r


def test_auto_hard_set_does_not_jump_to_another_minimum(ctx):
    """The final-set choice (auto.c, final_set_choice) compares the Tukey fit
    with a hard 0/1 set refined from it. At 30% noise the hard refinement
    can leave for another minimum (here, before the first-order range check:
    33.6 and 32.6 degrees off where the Tukey fit was 1.5 off, chosen on the
    hard fit's smaller first-order MSE): a hard fit more than 10 degrees from
    the Tukey one is not compared, and auto stays near the truth (64 px, FOV
    15, T on the axis; trials 4 and 28 of this seed)."""
    sc = synth.scene(64, 64, fov=15, T=(0.0, 0.0, 1.0), omega=(-0.05, 0.0, -0.1),
                     depth="uniform:2:4", rho=0.3, rng=1)
    fields = sc.trials(60, np.random.default_rng((1, 7)))
    with ctx.plan(64, 64, sc.camera, sigma_n=sc.sigma[0]) as plan:
        for i in (4, 28):
            m = plan.estimate(fields[i])
            err = np.degrees(ref.angle(m.T, sc.T))
            assert m.model == "general" and err < 5.0, (i, err, m.T_sigma_deg)
            assert m.T_sigma_deg < 90, (i, m.T_sigma_deg)
