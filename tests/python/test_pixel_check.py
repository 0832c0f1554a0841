"""The pixel-level check of the subspace methods (issue 11): a constraint
estimate that the pixels reject is flagged ``inconsistent``, with the pixel
fit as ``alternatives[0]``; on i.i.d. noise the check stays quiet."""
import math

import numpy as np
import pytest

import flowmotion
from flowmotion import cli, synth

SUBSPACE = ("subspace-biased", "subspace-whitened", "subspace-optimized")


def angle_deg(a, b):
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))))))


def blur(img, sigma):
    """Separable Gaussian blur (reflecting edges), numpy only."""
    r = int(3 * sigma + 0.5)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    out = img
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        p = np.pad(out, pad, mode="reflect")
        out = np.apply_along_axis(lambda v: np.convolve(v, k, mode="valid"), axis, p)
    return out


def blurred_scene(size=96, fov=40.0, sigma=3.0):
    """Flow as a smoothness-regularised estimator gives it: the motion field
    of a random-depth scene blurred (its parallax, what the constraint
    vectors measure, smeared across depth edges), plus 1% noise."""
    cam = flowmotion.Camera.from_fov(size, size, fov)
    sc = synth.scene(size, size, cam, T=(0.2, 0.1, 1.0), omega=(0.01, -0.02, 0.005),
                     depth="uniform:2:4", rho=0, rng=1)
    mean = float(np.hypot(sc.clean[..., 0], sc.clean[..., 1]).mean())
    smooth = np.stack([blur(sc.clean[..., k], sigma) for k in range(2)], -1)
    return cam, sc, smooth, 0.01 * mean


def test_confident_wrong_constraint_estimates_are_flagged(ctx):
    """Measured: the three methods 10-25 deg off with T_sigma 2-11 deg; every
    one more than 3 T_sigma off is flagged, and the pixel fit it offers is
    within 1 deg of the truth."""
    cam, sc, smooth, sd = blurred_scene()
    rng = np.random.default_rng(3)
    flagged = 0
    with ctx.plan(96, 96, cam) as plan:
        for _ in range(2):
            f = (smooth + rng.standard_normal(smooth.shape) * sd).astype(np.float32)
            for m in SUBSPACE:
                r = plan.estimate(f, method=m)
                err = angle_deg(r.T, sc.T)
                if err > 3 * r.T_sigma_deg:
                    assert r.inconsistent, (m, err, r.T_sigma_deg, r.pixel_check)
                if r.inconsistent:
                    flagged += 1
                    assert r.pixel_check > 18.42
                    alt = r.alternatives[0]
                    assert alt.model == "general" and alt.delta < 0
                    assert angle_deg(alt.T, sc.T) < 1.0
                    assert alt.T_sigma_deg > 0
                    assert any(w.startswith("inconsistent") for w in cli._warnings(r))
                    assert "inconsistent" in r.to_dict()["flags"]
    assert flagged >= 3


def test_quiet_on_independent_noise(ctx):
    """With i.i.d. noise the statistic is at most chi-square(2): no flag in
    25 trials, median near chi-square(2)'s 1.39 (or below: conservative)."""
    size = 64
    cam = flowmotion.Camera.from_fov(size, size, 60)
    sc = synth.scene(size, size, cam, T=(0.0, 0.0, 1.0), omega=(-0.05, 0.0, -0.1),
                     depth="uniform:2:4", rho=0, rng=1)
    sd = 0.02 * float(np.hypot(sc.clean[..., 0], sc.clean[..., 1]).mean())
    rng = np.random.default_rng(11)
    stats = {m: [] for m in ("subspace-whitened", "subspace-optimized")}
    with ctx.plan(size, size, cam) as plan:
        for _ in range(25):
            f = (sc.clean + rng.standard_normal(sc.clean.shape) * sd).astype(np.float32)
            for m in stats:
                r = plan.estimate(f, method=m)
                assert not r.inconsistent and r.alternatives == ()
                stats[m].append(r.pixel_check)
    for m, v in stats.items():
        assert max(v) < 18.42 and 0 < np.median(v) < 4, (m, v)


def test_the_check_can_be_turned_off_and_changes_nothing_else(ctx):
    cam, sc, smooth, sd = blurred_scene()
    f = (smooth + np.random.default_rng(3).standard_normal(smooth.shape) * sd).astype(np.float32)
    with ctx.plan(96, 96, cam) as on, ctx.plan(96, 96, cam, pixel_check=False) as off:
        for m in SUBSPACE:
            a, b = on.estimate(f, method=m), off.estimate(f, method=m)
            np.testing.assert_array_equal(a.T, b.T)
            np.testing.assert_array_equal(a.cov, b.cov)
            assert b.pixel_check == 0 and not b.inconsistent and b.alternatives == ()
            assert a.flags & ~int(flowmotion._core.lib.FM_FLAG_INCONSISTENT) == b.flags
        # the Bruss-Horn methods and auto are pixel-level fits themselves
        for m in ("bh-general", "bh-ml2", "auto"):
            assert on.estimate(f, method=m).pixel_check == 0
    with pytest.raises(TypeError, match="pixel_check"):
        ctx.plan(96, 96, cam, pixel_check=2)


# -- the block check of the constraint covariance (subspace.c) ----------------
def test_block_check_on_smoothed_flow(ctx):
    """The blurred scene with a non-rigid band (the top third drifts sideways
    by a fifth of the mean flow, like Yosemite's clouds): the constraint
    errors are correlated over whole regions, which the model covariance
    (noise of eq. 7, neighbour correlation kappa_c) misses. The block
    jackknife refutes it and widens the cone: every subspace-biased
    estimate, 7-16 deg off, is within 3 T_sigma of the truth, its kappa
    shows the inflation (measured 4.6-7.0, ratio error / T_sigma 0.9-1.7;
    without the check kappa is 1 and the cone that much narrower)."""
    size = 96
    cam = flowmotion.Camera.from_fov(size, size, 60.0)
    with ctx.plan(size, size, cam) as plan:
        for seed in range(4):
            sc = synth.scene(size, size, cam, T=(0.1, -0.15, 1.0), omega=(0.01, -0.02, 0.005),
                             depth="uniform:2:4", rho=0, rng=seed)
            mean = float(np.hypot(sc.clean[..., 0], sc.clean[..., 1]).mean())
            f = sc.clean.copy()
            f[: size // 3, :, 0] += 0.2 * mean
            f = np.stack([blur(f[..., k], 2.0) for k in range(2)], -1)
            f += np.random.default_rng(seed).standard_normal(f.shape) * 0.01 * mean
            r = plan.estimate(f.astype(np.float32), method="subspace-biased")
            err = angle_deg(r.T, sc.T)
            assert r.kappa > 3, (seed, r.kappa)
            assert err <= 3 * r.T_sigma_deg, (seed, err, r.T_sigma_deg)


def test_block_check_keeps_null_quiet(ctx):
    """Independent noise: the check's false alarms are 0.1% by construction;
    in 40 trials of a 64 x 64 field the reported kappa stays that of the
    neighbour correlation (below 2) in all but at most one."""
    size = 64
    cam = flowmotion.Camera.from_fov(size, size, 60)
    sc = synth.scene(size, size, cam, T=(0.3, 0.0, 1.0), omega=(-0.05, 0.0, -0.1),
                     depth="uniform:2:4", rho=0.03, rng=2)
    fired = 0
    with ctx.plan(size, size, cam, pixel_check=False) as plan:
        for f in sc.trials(20, np.random.default_rng(9)):
            for m in ("subspace-whitened", "subspace-optimized"):
                fired += plan.estimate(f, method=m).kappa > 2
    assert fired <= 1, fired


def test_block_check_yosemite_full_frame(ctx):
    """Yosemite, all 14 pairs, default Horn-Schunck flow, full frame (the sky
    included): subspace-biased and -whitened were 3-17 T_sigma off with no
    flag on 7 and 12 of 13 pairs (T_sigma 0.7-3 deg); now each estimate is
    flagged inconsistent or within 3 T_sigma of the README's T (measured:
    biased 0.4-1.3 T_sigma, whitened 0.3-2.6 unflagged)."""
    from conftest import YOSEMITE
    from flowmotion import flow as fmflow
    from flowmotion import io as fio
    frames = sorted((YOSEMITE / "frames").glob("yos*.pgm"))
    if len(frames) < 15:
        pytest.skip("../shared/data/yosemite/frames is not present")
    T = np.array([-0.0046, -0.1721, 0.9851])
    T /= np.linalg.norm(T)
    ims = [fio.read_gray(f) for f in frames]
    cam = flowmotion.Camera(324.2, 324.2, 157.5, 125.5)
    with ctx.plan(ims[0].shape[1], ims[0].shape[0], cam) as plan:
        for i in range(len(ims) - 1):
            flow = fmflow.horn_schunck(ims[i], ims[i + 1], context=ctx)
            for m in ("subspace-biased", "subspace-whitened"):
                r = plan.estimate(flow, method=m)
                err = angle_deg(r.T, T)
                print(i, m, f"{err:.2f} {r.T_sigma_deg:.2f} {r.kappa:.1f} {r.inconsistent}")
                assert r.inconsistent or err <= 3 * r.T_sigma_deg, (i, m, err, r.T_sigma_deg)
