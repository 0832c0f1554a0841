"""Cameras (issue 13, item 1): Camera.from_K / Camera.K, lens distortion in
OpenCV's model (flowmotion.distortion) against OpenCV itself where it is
installed, the pinhole resampling of a distorted camera's flow against an
exact synthetic field, motion recovered from a distorted camera, and the
command line's --calib / --K --dist with distortion."""
import json
import pathlib

import numpy as np
import pytest

import flowmotion
from flowmotion import cli
from flowmotion import distortion as fd
from flowmotion import io as fio
import reference as ref

DATA = pathlib.Path(__file__).resolve().parent / "data" / "calib"

K0 = [[100.0, 0.0, 63.5], [0.0, 95.0, 47.5], [0.0, 0.0, 1.0]]
# barrel (5 coefficients, as OpenCV's calibrateCamera), rational (8), thin
# prism (12), and 4 coefficients (Kalibr's radtan)
DISTS = [(-0.28, 0.09, 0.0012, -0.0004, -0.015),
         (0.2, -0.05, 0.001, 0.002, 0.01, 0.4, -0.02, 0.005),
         (-0.2, 0.05, 0.0, 0.001, 0.0, 0.0, 0.0, 0.0, 0.002, -0.001, 0.001, 0.0005),
         (-0.1, 0.02, 0.0005, 0.0005)]


# ---------------------------------------------------------------- from_K, K
def test_from_K_and_K_round_trip():
    cam = flowmotion.Camera.from_K(K0)
    assert cam == flowmotion.Camera(100.0, 95.0, 63.5, 47.5) and not cam.has_distortion
    K = cam.K
    assert K.dtype == np.float64 and K.shape == (3, 3)
    np.testing.assert_array_equal(K, K0)
    K[0, 0] = 1.0  # a new array each time: the camera is unchanged
    assert cam.fx == 100.0
    assert flowmotion.Camera.from_K(np.array(K0, np.float32).astype(np.int64) * 1) == \
        flowmotion.Camera(100.0, 95.0, 63.0, 47.0)
    d = flowmotion.Camera.from_K(np.asarray(K0), dist=np.array([DISTS[0]]).T)  # 5 x 1
    assert d.dist == DISTS[0] and d.has_distortion and d.pinhole == cam
    assert flowmotion.Camera.from_K(d.K, d.dist) == d
    # hashable, equal where equivalent: the plan caches key on it
    assert hash(flowmotion.Camera.from_K(K0, DISTS[0])) == hash(d)
    assert "dist=" in repr(d) and "dist" not in repr(cam)


@pytest.mark.parametrize("K,words", [
    ([[100, 0.5, 63.5], [0, 95, 47.5], [0, 0, 1]], "skew K[0][1] = 0.5, expected 0"),
    ([[100, 0, 63.5], [0, 95, 47.5], [0, 0, 2]], "last row (0, 0, 1)"),
    ([[100, 0, 63.5], [1, 95, 47.5], [0, 0, 1]], "K[1][0] = 0"),
    ([[100, 0, 63.5], [0, 95, 47.5]], "3 x 3 matrix"),
    ([[100, 0, 63.5], [0, np.nan, 47.5], [0, 0, 1]], "finite"),
    ([[-100, 0, 63.5], [0, 95, 47.5], [0, 0, 1]], "focal lengths must be positive"),
])
def test_from_K_refuses(K, words):
    with pytest.raises(ValueError) as exc:
        flowmotion.Camera.from_K(K)
    assert words in str(exc.value)


def test_from_K_refuses_what_is_not_numbers():
    with pytest.raises(TypeError, match="3 x 3 array of real numbers"):
        flowmotion.Camera.from_K([["a", "b", "c"]] * 3)
    with pytest.raises(TypeError, match="3 x 3 array of real numbers"):
        flowmotion.Camera.from_K(None)


def test_distortion_coefficients_checked_and_canonical():
    C = flowmotion.Camera
    base = C(100, 100, 50, 40)
    assert C(100, 100, 50, 40, dist=(0, 0, 0, 0, 0)) == base
    assert C(100, 100, 50, 40, dist=[]).dist == ()
    a = C(100, 100, 50, 40, dist=(0.1, 0, 0, 0))
    assert a.dist == (0.1, 0.0, 0.0, 0.0, 0.0)
    assert C(100, 100, 50, 40, dist=(0.1,) + (0,) * 13) == a
    assert len(C(100, 100, 50, 40, dist=(0,) * 5 + (0.1, 0, 0)).dist) == 8
    assert len(C(100, 100, 50, 40, dist=DISTS[2]).dist) == 12
    for bad, words in [((0.1, 0.2, 0, 0, 0, 0.3), "4, 5, 8, 12 or 14 coefficients"),
                       ((0.1, np.inf, 0, 0), "k2=inf"),
                       ((0,) * 12 + (0.01, 0), "tilted-sensor"),
                       (np.zeros((2, 3)), "must be a vector")]:
        with pytest.raises(flowmotion.errors.InvalidArgumentError) as exc:
            C(100, 100, 50, 40, dist=bad)
        assert words in str(exc.value)
    with pytest.raises(TypeError, match="sequence of 4, 5, 8"):
        C(100, 100, 50, 40, dist=0.1)


# ------------------------------------------------------- against OpenCV
@pytest.mark.parametrize("dist", DISTS)
def test_model_against_opencv(dist):
    cv2 = pytest.importorskip("cv2")
    cam = flowmotion.Camera.from_K(K0, dist)
    K, D = np.asarray(K0), np.asarray(dist, np.float64)
    rng = np.random.default_rng(1)
    pin = np.column_stack([rng.uniform(-10, 137, 400), rng.uniform(-10, 105, 400)])
    # forward: projectPoints of the rays (x, y, 1)
    rays = np.column_stack([(pin[:, 0] - 63.5) / 100.0, (pin[:, 1] - 47.5) / 95.0,
                            np.ones(len(pin))])
    proj, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, D)
    dist_px = fd.distort_points(pin, cam)
    np.testing.assert_allclose(dist_px, proj.reshape(-1, 2), rtol=0, atol=1e-9)
    # inverse: undistortPoints run to convergence (P = K: pinhole pixels)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-15)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4
        cv_und = cv2.undistortPointsIter(dist_px.reshape(-1, 1, 2), K, D, None, K, crit)
    else:  # OpenCV 5: undistortPoints takes the criteria
        cv_und = cv2.undistortPoints(dist_px.reshape(-1, 1, 2), K, D, R=None, P=K,
                                     criteria=crit)
    ours = fd.undistort_points(dist_px, cam)
    ok = np.isfinite(ours).all(axis=1)
    assert ok.all()
    # both are the root of the same equation: agreement to the tolerance of
    # the residual (TOL_PX) over the smallest singular value of d's Jacobian
    np.testing.assert_allclose(ours, cv_und.reshape(-1, 2), rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours, pin, rtol=0, atol=1e-6)


def test_map_against_opencv_init_undistort_rectify_map():
    cv2 = pytest.importorskip("cv2")
    cam = flowmotion.Camera.from_K(K0, DISTS[0])
    mx, my = cv2.initUndistortRectifyMap(np.asarray(K0), np.asarray(DISTS[0]), None,
                                         np.asarray(K0), (128, 96), cv2.CV_32FC1)
    u = fd.Undistortion(cam, 128, 96)
    # OpenCV stores float32 maps: coordinates < 128 to 2^-17 relative
    np.testing.assert_allclose(u.map_x, mx, rtol=0, atol=2e-3)
    np.testing.assert_allclose(u.map_y, my, rtol=0, atol=2e-3)


# ------------------------------------------------------- synthetic fields
def pinhole_flow(x, y, T, omega, Z, cam):
    """[EB] eq. 1 (as flowmotion.synth.motion_field) at any normalised x, y."""
    A, B, C = omega
    u = (-T[0] + x * T[2]) / Z + A * x * y - B * (1 + x * x) + C * y
    v = (-T[1] + y * T[2]) / Z + A * (1 + y * y) - B * x * y - C * x
    return u * cam.fx, v * cam.fy


def smooth_depth(x, y):
    """A smooth scene that is not a plane (a plane is ambiguous): Z in
    [1.7, 4.3] over the field of view."""
    return 3.0 + np.sin(3 * x) * np.cos(2 * y) + 0.3 * x


def distorted_field(cam, w, h, T, omega):
    """The flow of the distorted camera at its pixel grid, exactly: each
    distorted pixel q is a pinhole pixel p = d^-1(q) (inverted to 1e-8 px),
    which moves to p + u(p) (the pinhole field), imaged at d(p + u(p))."""
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    q = np.stack([cols, rows], axis=-1)
    p = fd.undistort_points(q, cam)
    x, y = (p[..., 0] - cam.cx) / cam.fx, (p[..., 1] - cam.cy) / cam.fy
    u, v = pinhole_flow(x, y, T, omega, smooth_depth(x, y), cam)
    moved = fd.distort_points(np.stack([p[..., 0] + u, p[..., 1] + v], axis=-1), cam)
    return moved - q


T_TRUE = ref.unit((0.5, -0.3, 1.0))
SPEED = 0.1  # |T| per frame: flows of 1-5 pixels, as a flow network gives
OMEGA = np.array([0.003, -0.002, 0.004])
W, H = 128, 96


@pytest.mark.parametrize("dist", DISTS[:3])
def test_resampled_flow_is_the_pinhole_flow(dist):
    """The resampled field equals the pinhole field on the valid pixels to
    the bilinear interpolation bound (1/8)(max|F_xx| + max|F_yy|) (unit
    grid) of the distorted field F, mapped by the inverse Jacobian of d."""
    cam = flowmotion.Camera.from_K(K0, dist)
    F = distorted_field(cam, W, H, SPEED * T_TRUE, OMEGA)
    und = fd.undistortion(cam, W, H)
    got = und.flow(F.astype(np.float32))
    x, y = ref.grid(W, H, cam)
    truth = np.stack(pinhole_flow(x, y, SPEED * T_TRUE, OMEGA, smooth_depth(x, y), cam), axis=-1)
    ok = und.valid
    assert np.isfinite(got[ok]).all() and np.isnan(got[~ok]).all()
    assert ok.mean() > 0.5
    fxx = np.abs(np.diff(F, 2, axis=1)).max()
    fyy = np.abs(np.diff(F, 2, axis=0)).max()
    # the largest norm of J^-1 (pixels per pixel) on the grid
    J = np.stack([und._ja, und._jb, und._jc, und._je], axis=-1).reshape(-1, 2, 2)
    jinv = np.linalg.norm(J, 2, axis=(1, 2)).max() * max(cam.fx, cam.fy) / min(cam.fx, cam.fy)
    # second differences on the grid understate the largest F'' between
    # pixels by O(third derivatives): a factor 1.25 for it; float32 flow of <= 8 px: 1e-6
    bound = 1.25 * jinv * (fxx + fyy) / 8 + 1e-6
    err = np.abs(got[ok] - truth[ok]).max()
    assert err < bound, (err, bound)
    # without the resampling the same flow is far from the pinhole field
    assert np.abs(F[ok] - truth[ok]).max() > 100 * bound


def test_invalid_pixels_of_the_resampling():
    cam = flowmotion.Camera.from_K(K0, (0.3, 0.1, 0, 0, 0))  # pincushion: corners fall out
    und = fd.undistortion(cam, W, H)
    assert not und.valid[0, 0] and und.valid[H // 2, W // 2]
    out = (und.map_x < 0) | (und.map_x > W - 1) | (und.map_y < 0) | (und.map_y > H - 1)
    assert np.array_equal(~und.valid, out)
    flow = np.ones((H, W, 2), np.float32)
    flow[10, 10] = np.nan
    flow[20, 30] = 1e10  # .flo "unknown"
    mask = np.ones((H, W), bool)
    mask[40:50, 60:70] = False
    got = und.flow(flow, mask)
    bad = np.isnan(got[..., 0])
    for r, c in ((10, 10), (20, 30), (45, 65)):
        # every pinhole pixel whose stencil touches (r, c) is invalid
        near = (np.abs(und.map_x - c) < 1) & (np.abs(und.map_y - r) < 1) & und.valid
        assert near.any() and bad[near].all()
    pm = und.mask(mask)
    near = (np.abs(und.map_x - 65) < 1) & (np.abs(und.map_y - 45) < 1) & und.valid
    assert not pm[near].any() and not pm[~und.valid].any() and pm[und.valid].mean() > 0.8
    # a fold: strong barrel distortion turns back beyond r_max, no inverse
    fold = flowmotion.Camera(100, 100, 63.5, 47.5, dist=(-0.6, 0, 0, 0, 0))
    r_max = fd.undistortion(fold, W, H).r_max
    assert abs(r_max - np.sqrt(1 / 1.8)) < 1e-3  # d/dr r (1 - 0.6 r^2) = 0
    # r_d = 0.55 is beyond the largest r (1 - 0.6 r^2) = 0.497: no inverse
    far = fd.undistort_points([[63.5 + 100 * 0.55, 47.5]], fold)
    assert np.isnan(far).all()


@pytest.mark.parametrize("method", ["bh-general", "bh-ml2"])
def test_motion_from_a_distorted_camera(ctx, method):
    """Noise-free general motion through a distorted camera recovered to the
    pinhole tests' accuracy (test_methods: 1e-4 rad, 1e-6 rad/frame); the
    same flow taken as pinhole is wrong by far more."""
    cam = flowmotion.Camera.from_K(K0, DISTS[0])
    F = distorted_field(cam, W, H, SPEED * T_TRUE, OMEGA).astype(np.float32)
    with ctx.plan(W, H, cam) as plan:
        m = plan.estimate(F, method=method)
        assert plan.undistortion.n_valid == m.n_valid
        z = plan.depth(F, m)
    assert ref.angle(m.T, T_TRUE) < 1e-4
    np.testing.assert_allclose(m.omega, OMEGA, rtol=0, atol=1e-6)
    x, y = ref.grid(W, H, cam)
    ok = np.isfinite(z)
    assert ok.sum() > 0.5 * W * H
    np.testing.assert_allclose(z[ok] * SPEED, smooth_depth(x, y)[ok], rtol=2e-3)
    with ctx.plan(W, H, cam.pinhole) as plan:
        wrong = plan.estimate(F, method=method)
    assert ref.angle(wrong.T, T_TRUE) > 100 * 1e-4
    # the cached plans of flowmotion.estimate / estimate_many take it too
    m2 = flowmotion.estimate(F, cam, method=method)
    np.testing.assert_array_equal(m2.T, m.T)


def test_estimate_many_and_masks_of_a_distorted_camera(ctx):
    cam = flowmotion.Camera.from_K(K0, DISTS[0])
    F = distorted_field(cam, W, H, SPEED * T_TRUE, OMEGA).astype(np.float32)
    mask = np.ones((H, W), bool)
    mask[30:60, 40:90] = False
    G = F.copy()
    G[~mask] = 50.0  # garbage where the mask (distorted pixels) excludes
    with ctx.plan(W, H, cam) as plan:
        one = plan.estimate(F, method="bh-general")
        masked = plan.estimate(G, method="bh-general", mask=mask)
        many = plan.estimate_many(np.stack([F, G, F]), method="bh-general",
                                  masks=np.stack([np.ones_like(mask), mask, mask]))
        shared = plan.estimate_many(iter([G, G]), method="bh-general", mask=mask)
        planar = plan.estimate_many(np.stack([F]).transpose(0, 3, 1, 2), method="bh-general",
                                    layout="n2hw")
        with pytest.raises(ValueError) as exc:
            plan.estimate_many(iter([F, F[:5]]), method="bh-general")
    assert ref.angle(masked.T, T_TRUE) < 1e-4 and masked.n_valid < one.n_valid
    np.testing.assert_array_equal(many[0].T, one.T)
    np.testing.assert_array_equal(many[1].T, masked.T)
    np.testing.assert_array_equal(shared[1].T, masked.T)
    np.testing.assert_array_equal(planar[0].T, one.T)
    assert exc.value.index == 1 and len(exc.value.completed) == 1
    many = flowmotion.estimate_many(np.stack([F, F]), cam, method="bh-general")
    np.testing.assert_array_equal(many[1].T, one.T)


# ------------------------------------------------------------------ CLI
def run(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def distorted_scene(tmp_path_factory):
    cal = fio.read_calibration(DATA / "opencv.yaml")  # 640 x 480, k1 = -0.28
    cam = cal.to_camera()
    # the calibration at 1/5 of its size: K scaled, the same coefficients
    small = flowmotion.Camera.from_K(np.diag([0.2, 0.2, 1.0]) @ cal.K, cal.dist)
    d = tmp_path_factory.mktemp("camera-cli")
    F = distorted_field(small, W, H, SPEED * T_TRUE, OMEGA).astype(np.float32)
    fio.write_flo(d / "d.flo", F)
    K = small.K
    text = (DATA / "opencv.yaml").read_text()
    for old, new in (("5.2316486640390681e+02", K[0, 0]), ("5.2489903427231402e+02", K[1, 1]),
                     ("3.1876271789484403e+02", K[0, 2]), ("2.4211337193117012e+02", K[1, 2]),
                     ("image_width: 640", f"image_width: {W}"),
                     ("image_height: 480", f"image_height: {H}")):
        assert old in text
        text = text.replace(old, new if isinstance(new, str) else repr(float(new)))
    (d / "small.yaml").write_text(text)
    assert fio.read_calibration(d / "small.yaml").to_camera() == small
    assert cam.dist == small.dist
    return d, small


def test_cli_calibration_with_distortion(capsys, distorted_scene):
    d, cam = distorted_scene
    status, out, err = run(capsys, "estimate", d / "d.flo", "--calib", d / "small.yaml",
                           "--json")
    assert status == 0, err
    rec = json.loads(out)
    assert ref.angle(rec["T"], T_TRUE) < 1e-4
    np.testing.assert_allclose(rec["omega"], OMEGA, rtol=0, atol=1e-6)
    K = ",".join(repr(float(v)) for v in cam.K.ravel())
    dist = ",".join(repr(v) for v in cam.dist)
    status, out2, err = run(capsys, "estimate", d / "d.flo", "--K", K, "--dist", dist, "--json")
    assert status == 0, err
    assert json.loads(out2)["T"] == rec["T"]
    # without the distortion the answer is far off (what the option fixes)
    status, out3, err = run(capsys, "estimate", d / "d.flo", "--K", K, "--json")
    assert status == 0 and ref.angle(json.loads(out3)["T"], T_TRUE) > 1e-2


@pytest.mark.parametrize("argv,words", [
    (["--calib", "{d}/small.yaml", "--dist", "0.1,0,0,0"], "--dist goes with --K"),
    (["--fx", "100", "--dist", "0.1,0,0"], "4, 5, 8, 12 or 14 coefficients"),
    (["--fx", "100", "--dist", "0.1,x,0,0"], "--dist: expected 4, 5, 8, 12 or 14 numbers"),
    (["--fx", "100", "--dist", "0,0,0,0,0,0,0,0,0,0,0,0,0.1,0"], "tilted-sensor"),
])
def test_cli_dist_errors(capsys, distorted_scene, argv, words):
    d, _ = distorted_scene
    argv = [str(a).replace("{d}", str(d)) for a in argv]
    status, out, err = run(capsys, "estimate", d / "d.flo", *argv)
    assert status == 2 and out == "", err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err


def test_cli_plot_with_distortion(capsys, distorted_scene, tmp_path):
    pytest.importorskip("matplotlib")
    d, _ = distorted_scene
    status, out, err = run(capsys, "plot", d / "d.flo", "--calib", d / "small.yaml",
                           "--frame", _frame(d), "-o", tmp_path / "p.png", "--dpi", "40")
    assert status == 0, err
    assert (tmp_path / "p.png").read_bytes().startswith(b"\x89PNG")


def _frame(d):
    rng = np.random.default_rng(3)
    img = (rng.uniform(0, 255, (H, W))).astype(np.uint8)
    path = d / "frame.pgm"
    fio.write_pgm(path, img) if hasattr(fio, "write_pgm") else path.write_bytes(
        b"P5\n%d %d\n255\n" % (W, H) + img.tobytes())
    return path


def test_analysis_and_viz_resample_a_distorted_camera():
    """flowmotion.analysis and viz.derotated_flow see the pinhole flow, as the
    estimators do; crlb (a pinhole formula) refuses a distorted camera."""
    from flowmotion import analysis, viz
    cam = flowmotion.Camera.from_K(K0, DISTS[0])
    F = distorted_field(cam, W, H, SPEED * T_TRUE, OMEGA).astype(np.float32)
    pin = fd.undistort_flow(F, cam)
    a = analysis.constraints(F, cam)
    b = analysis.constraints(pin, cam.pinhole)
    np.testing.assert_array_equal(a.tau, b.tau)
    m = flowmotion.estimate(F, cam, method="bh-general")
    np.testing.assert_array_equal(viz.derotated_flow(F, m, cam),
                                  viz.derotated_flow(pin, m, cam.pinhole))
    with pytest.raises(ValueError, match="crlb is for the pinhole model"):
        analysis.crlb(cam, W, H, T_TRUE, OMEGA, 3.0, 0.1)


def test_a_distortion_that_leaves_no_pixel_is_refused(ctx):
    # a K for a larger image and pincushion distortion: every pinhole pixel
    # of a 16 x 12 image is imaged outside it
    cam = flowmotion.Camera(100, 100, 300.0, 200.0, dist=(0.5, 0, 0, 0, 0))
    with pytest.raises(flowmotion.errors.InvalidArgumentError,
                       match="leaves no pixel of a 16 x 12 image"):
        ctx.plan(16, 12, cam)
    with pytest.raises(flowmotion.errors.InvalidArgumentError, match="leaves no pixel"):
        flowmotion.estimate(np.zeros((12, 16, 2), np.float32), cam)


def test_cli_frames_with_distortion(capsys, tmp_path):
    """`frames` estimates from the Horn-Schunck flow of distorted frames through
    the same resampling: pincushion distortion leaves the corners out of
    n_valid, and the rows are those of the resampled flow's estimate."""
    pytest.importorskip("flowmotion.flow")
    from test_cli import H as FH, W as FW, _textured_frames
    paths = []
    for k, img in enumerate(_textured_frames(2)):
        paths.append(tmp_path / f"f{k}.pgm")
        fio.write_pnm(paths[-1], img)
    status, out, err = run(capsys, "frames", *paths, "--fx", "100", "--dist=0.3,0,0,0",
                           "--method", "bh-rotation", "--json", "--no-progress",
                           "--flow-dir", tmp_path)
    assert status == 0, err
    rec = json.loads(out.splitlines()[0])
    cam = flowmotion.Camera(100, 100, 0.5 * (FW - 1), 0.5 * (FH - 1), dist=(0.3, 0, 0, 0))
    und = fd.undistortion(cam, FW, FH)
    assert 0.5 * FW * FH < rec["n_valid"] <= und.n_valid < FW * FH
    flow = fio.read_flo(sorted(tmp_path.glob("flow_*.flo"))[0])  # the distorted flow
    m = flowmotion.estimate(flow, cam, method="bh-rotation")
    np.testing.assert_allclose(rec["omega"], m.omega, rtol=1e-6, atol=0)


def test_trajectory_of_a_distorted_camera(tmp_path):
    """sequence.trajectory with a distorted camera: the estimate and the
    scale step both work on the pinhole grid, so three pairs of one motion
    give the T, Omega and scale ratios of the same pinhole flow (up to the
    resampling's interpolation), and not those of the distorted pixels
    read as pinhole ones."""
    from flowmotion import sequence
    cam = flowmotion.Camera(110.0, 110.0, 63.5, 47.5, dist=DISTS[0])
    pin = cam.pinhole
    dflow = distorted_field(cam, W, H, SPEED * T_TRUE, OMEGA).astype(np.float32)
    cols, rows = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    x, y = (cols - pin.cx) / pin.fx, (rows - pin.cy) / pin.fy
    pflow = np.stack(pinhole_flow(x, y, SPEED * T_TRUE, OMEGA, smooth_depth(x, y), pin),
                     -1).astype(np.float32)
    kw = dict(kind="flows", method="bh-ml2", robust=None, progress=False)
    t_d = sequence.trajectory([dflow] * 3, cam, **kw)
    t_p = sequence.trajectory([pflow] * 3, pin, **kw)
    for sd, sp in zip(t_d.steps, t_p.steps):
        assert np.degrees(np.arccos(min(1, abs(sd.motion.T @ sp.motion.T)))) < 0.05
        assert np.abs(sd.motion.omega - sp.motion.omega).max() < 1e-4
    assert [s.status for s in t_d.steps] == ["reference", "measured", "measured"]
    np.testing.assert_allclose(t_d.ratios, t_p.ratios, rtol=3e-3)
