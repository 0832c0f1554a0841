"""flowmotion.synth: the scenes are exactly rigid where they should be
(the estimators recover the motion from noise-free fields), the noise models
scale as documented, and bad arguments are refused."""
import math

import numpy as np
import pytest

import flowmotion
import reference as ref
from flowmotion import synth

CAM = flowmotion.Camera(150.0, 170.0, 40.0, 60.0)  # off-centre, fx != fy
W, H = 96, 80
T_OFF = ref.unit((0.5, -0.3, 1.0))  # 32 degrees off-axis
OMEGA = np.array([0.003, -0.002, 0.004])


def test_motion_field_matches_reference(rng):
    depth = ref.random_depth(rng, W, H)
    ours = synth.motion_field(CAM, W, H, 2.5 * T_OFF, OMEGA, depth)
    np.testing.assert_allclose(ours, ref.motion_field(W, H, CAM, 2.5 * T_OFF, OMEGA, depth),
                               rtol=1e-13, atol=1e-12)
    # points at infinity move with the rotation only
    far = synth.motion_field(CAM, W, H, T_OFF, OMEGA, np.inf)
    np.testing.assert_allclose(far, ref.motion_field(W, H, CAM, (0, 0, 0), OMEGA,
                                                     np.ones((H, W))), atol=1e-12)


@pytest.mark.parametrize("depth", ["uniform:2:10", "loguniform:1:20"])
@pytest.mark.parametrize("method", ["subspace-whitened", "subspace-optimized", "bh-ml2"])
def test_noise_free_random_depth_is_rigid(ctx, depth, method):
    sc = synth.scene(W, H, CAM, T=3 * T_OFF, omega=OMEGA, depth=depth, rng=5)
    assert np.all(sc.flow == sc.clean.astype(np.float32))  # no noise asked for
    np.testing.assert_allclose(np.linalg.norm(sc.T), 1.0)
    with ctx.plan(W, H, CAM) as plan:
        m = plan.estimate(sc.flow, method=method)
        assert ref.angle(m.T, sc.T) < 1e-4
        np.testing.assert_allclose(m.omega, OMEGA, atol=1e-6)
        # Scene.depth is in units of |T|, as Plan.depth returns it
        z = plan.depth(sc.flow, m)
        x, y = ref.grid(W, H, CAM)
        far = np.hypot(-sc.T[0] + x * sc.T[2], -sc.T[1] + y * sc.T[2]) > 0.02
        np.testing.assert_allclose(z[far], sc.depth[far], rtol=1e-2)


def test_loguniform_depth_range(rng):
    z = synth.loguniform_depth(200, 100, 1.0, 100.0, rng)
    assert z.min() >= 1.0 and z.max() <= 100.0
    # log-uniform: the median is the geometric mean of the range
    assert abs(np.log10(np.median(z)) - 1.0) < 0.05


def test_plane_is_rigid_and_invisible_to_the_subspace_constraints(ctx):
    from flowmotion import analysis
    T = ref.unit((0.2, -0.1, 1.0))
    sc = synth.scene(W, H, CAM, T=T, depth="plane:0.1:-0.3:1:4", rng=0)
    x, y = ref.grid(W, H, CAM)
    # the points lie on n . X = d
    X = np.stack([x * sc.depth, y * sc.depth, sc.depth], -1)
    np.testing.assert_allclose(X @ np.array([0.1, -0.3, 1.0]), 4.0, rtol=1e-12)
    with ctx.plan(W, H, CAM) as plan:
        assert ref.angle(plan.estimate(sc.flow, method="bh-translation").T, T) < 1e-5
    # 1/Z is linear in x, y on a plane: every constraint vanishes
    tau = analysis.constraints(sc.clean, CAM).tau
    flow_tau = analysis.constraints(synth.scene(W, H, CAM, T=T, rng=0).clean, CAM).tau
    assert np.abs(tau).max() < 1e-12 * np.abs(flow_tau).max() + 1e-15


def test_terrain_geometry_and_rigidity(ctx):
    cam = flowmotion.Camera.from_fov(120, 90, 50)
    # nearly flat ground: the ray cast must give Z = altitude / (y cos p + sin p)
    flat = synth.terrain_depth(cam, 120, 90, altitude=2.0, pitch_deg=10, amplitude=1e-7,
                               max_distance=200, rng=1)
    x, y = ref.grid(120, 90, cam)
    dy = y * math.cos(math.radians(10)) + math.sin(math.radians(10))
    ground = dy * 200 / np.sqrt(x * x + dy * dy + (math.cos(math.radians(10))
                                                   - y * math.sin(math.radians(10))) ** 2) > 2.01
    np.testing.assert_allclose(flat[ground], 2.0 / dy[ground], rtol=1e-6)
    assert np.all(np.isinf(flat[dy <= 0]))  # above the horizon: sky
    # hilly terrain: sky at the top rows, ground at the bottom, depth finite there
    sc = synth.scene(120, 90, cam, T=ref.unit((0.05, -0.1, 1.0)),
                     omega=(0.0005, 0.002, -0.001), depth="terrain:1:6", rng=3)
    sky = np.isinf(sc.depth)
    assert sky[0].all() and not sky[-1].any() and 0.1 < sky.mean() < 0.6
    with ctx.plan(120, 90, cam) as plan:
        for method in ("bh-general", "bh-ml2"):
            m = plan.estimate(sc.flow, method=method)
            assert ref.angle(m.T, sc.T) < 1e-3, method
            np.testing.assert_allclose(m.omega, sc.omega, atol=1e-6)


def test_moving_region_and_outliers(ctx):
    region = synth.MovingRegion(box=(10, 40, 20, 60), T=(2.0, 0.5, -1.0), omega=(0, 0.01, 0))
    sc = synth.scene(W, H, CAM, T=T_OFF, omega=OMEGA, depth="uniform:2:6", moving=region,
                     outliers=0.02, rng=9)
    assert sc.moving.sum() == 30 * 40 and sc.moving[10:40, 20:60].all()
    assert sc.outliers.sum() == round(0.02 * W * H)
    rigid_field = synth.motion_field(CAM, W, H, T_OFF, OMEGA, sc.depth)
    # sc.depth is Z / |T| with |T| = np.linalg.norm(T_OFF), 1 to within an ulp
    # that depends on the BLAS kernel: the two fields agree to a few ulps of
    # their largest terms (not relative to a component that cancels to ~0)
    np.testing.assert_allclose(sc.clean[~sc.moving], rigid_field[~sc.moving], rtol=1e-12,
                               atol=100 * np.finfo(float).eps * np.abs(rigid_field).max())
    assert np.abs(sc.clean[sc.moving] - rigid_field[sc.moving]).min() > 0
    keep = sc.rigid & ~sc.outliers
    np.testing.assert_allclose(sc.flow[keep], sc.clean[keep].astype(np.float32))
    with ctx.plan(W, H, CAM) as plan:
        good = plan.estimate(sc.flow, method="subspace-optimized", mask=sc.rigid)
        bad = plan.estimate(sc.flow, method="subspace-optimized")
    assert ref.angle(good.T, sc.T) < 1e-4
    assert ref.angle(bad.T, sc.T) > 1e-2  # the region and the outliers do matter


def test_noise_models_scale(rng):
    sc = synth.scene(W, H, CAM, T=T_OFF, omega=OMEGA, rho=0.05, rng=rng)
    mean_len = np.mean(np.hypot(sc.clean[..., 0], sc.clean[..., 1]))
    assert sc.sigma == (pytest.approx(0.05 * mean_len),) * 2
    noise = sc.flow - sc.clean
    assert np.std(noise) == pytest.approx(0.05 * mean_len, rel=0.03)
    assert abs(np.mean(noise)) < 0.01 * 0.05 * mean_len * 3
    # sigma = s f: isotropic in normalised units, so per pixel s fx and s fy
    sc2 = synth.scene(W, H, CAM, T=T_OFF, s=0.002, rng=rng)
    assert sc2.sigma == (pytest.approx(0.3), pytest.approx(0.34))
    d = sc2.flow - sc2.clean
    assert np.std(d[..., 0]) == pytest.approx(0.3, rel=0.04)
    assert np.std(d[..., 1]) == pytest.approx(0.34, rel=0.04)
    # the trial batch: fresh noise per trial at the scene's sigma
    batch = sc.trials(40, rng)
    assert batch.shape == (40, H, W, 2) and batch.dtype == np.float32
    assert np.std(batch - sc.clean) == pytest.approx(sc.sigma[0], rel=0.01)
    assert not np.array_equal(batch[0], batch[1])


def test_seeded():
    a = synth.scene(32, 24, fov=40, T=T_OFF, depth="loguniform:1:5", rho=0.1, outliers=0.05,
                    rng=42)
    b = synth.scene(32, 24, fov=40, T=T_OFF, depth="loguniform:1:5", rho=0.1, outliers=0.05,
                    rng=np.random.default_rng(42))
    np.testing.assert_array_equal(a.flow, b.flow)
    np.testing.assert_array_equal(a.trials(3, 7), b.trials(3, 7))
    c = synth.scene(32, 24, fov=40, T=T_OFF, depth="loguniform:1:5", rho=0.1, rng=43)
    assert not np.array_equal(a.depth, c.depth)


def test_earnshaw_scene():
    sc = synth.earnshaw_scene(rho=0.05, rng=1)
    assert (sc.width, sc.height) == (64, 64)
    assert sc.camera == flowmotion.Camera(160, 160, 31.5, 31.5)
    np.testing.assert_allclose(sc.T, [-0.4472136, 0, 0.8944272], atol=1e-7)
    np.testing.assert_array_equal(sc.omega, [-0.05, 0, -0.1])
    assert 2 <= sc.depth.min() and sc.depth.max() <= 4


@pytest.mark.parametrize("kwargs,words", [
    (dict(depth="gaussian:1:2"), "unknown depth model"),
    (dict(depth="uniform:2"), "takes 2..2"),
    (dict(depth="uniform:a:b"), "numbers"),
    (dict(depth="uniform:4:2"), "zmin <= zmax"),
    (dict(depth=np.ones((3, 3))), "shape"),
    (dict(depth=-np.ones((24, 32))), "positive"),
    (dict(depth="plane:1:0:0.01:1"), "in front"),
    (dict(rho=0.1, s=0.01), "either rho"),
    (dict(rho=-1), ">= 0"),
    (dict(outliers=1.0), "fraction"),
    (dict(T=(1, 0)), "3-vector"),
    (dict(moving=synth.MovingRegion(box=(0, 50, 0, 10))), "outside"),
])
def test_bad_arguments(kwargs, words):
    with pytest.raises(ValueError, match=words):
        synth.scene(32, 24, fov=40, rng=0, **kwargs)


def test_bad_types_and_camera():
    with pytest.raises(ValueError, match="camera .* or fov"):
        synth.scene(32, 24)
    with pytest.raises(ValueError, match="not both"):
        synth.scene(32, 24, CAM, fov=30)
    with pytest.raises(TypeError, match="Generator"):
        synth.scene(32, 24, fov=30, rng="seed")
    with pytest.raises(TypeError, match="MovingRegion"):
        synth.scene(32, 24, fov=30, moving=(0, 1, 0, 1))
    with pytest.raises(ValueError, match="amplitude"):
        synth.terrain_depth(CAM, 32, 24, altitude=1.0, amplitude=2.0)
    with pytest.raises(ValueError, match="positive integer"):
        synth.scene(32, 24, fov=30).trials(0)
