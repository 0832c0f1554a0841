"""flowmotion.viz and `flowmotion plot` (issue 13 item 6): the derotated
flow, the focus of expansion's confidence region, the robust depth range,
masked / invalid / rejected pixels shown as such, the output formats.

The geometry is checked against the independent model of reference.py and
against the definitions (the region's boundary is where the Mahalanobis
distance of the tangent-plane offset is the chi-square quantile); the
figure by its artists (which panels, which pixels in which colour, what the
legend and titles say), not by pixel snapshots."""
import dataclasses
import math
import re

import numpy as np
import pytest

import flowmotion
from flowmotion import io as fio
from flowmotion import viz
import reference as ref
from test_cli import one_line_error, run

W, H = 96, 72
CAM = flowmotion.Camera(100.0, 110.0, 50.5, 33.5)
T_TRUE = ref.unit((0.2, -0.1, 1.0))
OMEGA_TRUE = np.array([0.002, -0.001, 0.003])
EPS32 = float(np.finfo(np.float32).eps)


def _tangent(T):
    """e1 = unit(T x a), a the axis of T's smallest |component|, e2 = T x e1
    (fm_motion.tangent's definition)."""
    T = ref.unit(T)
    a = np.eye(3)[int(np.argmin(np.abs(T)))]
    e1 = ref.unit(np.cross(T, a))
    return np.stack([e1, np.cross(T, e1)], axis=1)


def _motion(T=T_TRUE, omega=OMEGA_TRUE, cov=None, flags=0x03, **kw):
    T = ref.unit(T)
    return flowmotion.Motion(T=T, omega=np.asarray(omega, float), eigenvalues=np.zeros(3),
                             eigenvectors=np.eye(3), condition=1.0, residual=0.0,
                             n_valid=W * H, method="bh-general", flags=flags,
                             cov=cov, tangent=_tangent(T), **kw)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(11)
    depth = ref.random_depth(rng, W, H, 2.0, 6.0)
    flow = ref.motion_field(W, H, CAM, T_TRUE, OMEGA_TRUE, depth)
    return flow, depth


# ---------------------------------------------------------------- geometry
def test_derotated_flow_is_the_translational_field(scene):
    """flow - B Omega = (1/Z) A T: the same scene without rotation (reference
    model), to the float32 rounding of the input flow."""
    flow, depth = scene
    f32 = flow.astype(np.float32)
    d = viz.derotated_flow(f32, _motion(), CAM)
    want = ref.motion_field(W, H, CAM, T_TRUE, (0.0, 0.0, 0.0), depth)
    tol = 4 * EPS32 * float(np.abs(flow).max())
    np.testing.assert_allclose(d, want, rtol=0, atol=tol)
    np.testing.assert_allclose(viz.rotational_flow(OMEGA_TRUE, CAM, W, H),
                               flow - want, rtol=0, atol=1e-12)


def test_derotated_flow_radiates_from_the_foe(scene):
    """Each derotated vector lies on the line through the FOE and points away
    from it (positive depth): cross product 0 to rounding, dot product > 0."""
    flow, _ = scene
    d = viz.derotated_flow(flow, _motion(), CAM)
    fx, fy = viz.focus_of_expansion(T_TRUE, CAM)
    cols, rows = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    px, py = cols - fx, rows - fy
    cross = px * d[..., 1] - py * d[..., 0]
    dot = px * d[..., 0] + py * d[..., 1]
    norm = np.hypot(px, py) * np.hypot(d[..., 0], d[..., 1])
    far = np.hypot(px, py) > 2.0
    assert np.max(np.abs(cross[far]) / norm[far]) < 1e-9
    assert np.all(dot[far] > 0)


def test_derotated_flow_keeps_invalid_pixels_invalid(scene):
    flow, _ = scene
    f = flow.copy()
    f[3, 4] = np.nan
    f[5, 6, 1] = 1e10                       # the .flo unknown marker
    d = viz.derotated_flow(f, _motion(), CAM)
    assert np.isnan(d[3, 4]).all() and np.isnan(d[5, 6]).all()
    assert np.isfinite(np.delete(d.reshape(-1, 2), [3 * W + 4, 5 * W + 6], axis=0)).all()
    with pytest.raises(ValueError, match=r"\(H, W, 2\)"):
        viz.derotated_flow(f[..., 0], _motion(), CAM)
    with pytest.raises(ValueError, match="omega must be 3 finite numbers"):
        viz.rotational_flow([0.0, np.nan, 0.0], CAM, W, H)


def test_foe_region_on_the_optical_axis_is_a_circle():
    """T = z, isotropic sigma: the boundary directions are sqrt(q) sigma from
    the axis, so the region is the circle of radius f tan(sqrt(q) sigma)
    (q = 5.991 for 95%: -2 ln 0.05)."""
    cam = flowmotion.Camera(200.0, 200.0, 60.0, 40.0)
    sigma = math.radians(2.0)
    cov = np.zeros((5, 5))
    cov[0, 0] = cov[1, 1] = sigma ** 2
    pts = viz.foe_region(_motion(T=(0, 0, 1), cov=cov), cam, level=0.95)
    r = np.hypot(pts[:, 0] - 60.0, pts[:, 1] - 40.0)
    q = -2.0 * math.log(0.05)
    assert abs(q - 5.991) < 1e-3
    np.testing.assert_allclose(r, 200.0 * math.tan(math.sqrt(q) * sigma), rtol=1e-12)


def test_foe_region_boundary_is_the_confidence_contour():
    """Off-axis T, correlated anisotropic covariance: back-project every
    boundary point to a direction, take its tangent-plane coordinates by the
    log map at T, and its Mahalanobis distance is the chi-square quantile."""
    T = ref.unit((0.3, -0.2, 1.0))
    s1, s2, rho = math.radians(3.0), math.radians(1.0), 0.6
    cov = np.zeros((5, 5))
    cov[:2, :2] = [[s1 * s1, rho * s1 * s2], [rho * s1 * s2, s2 * s2]]
    for level in (0.5, 0.95, 0.99):
        pts = viz.foe_region(_motion(T=T, cov=cov), CAM, level=level)
        assert pts.shape == (180, 2)
        q = -2.0 * math.log1p(-level)
        E = _tangent(T)
        cinv = np.linalg.inv(cov[:2, :2])
        for c, r in pts[::7]:
            d = ref.unit(((c - CAM.cx) / CAM.fx, (r - CAM.cy) / CAM.fy, 1.0))
            ang = math.acos(min(1.0, float(d @ T)))
            t = E.T @ (d - (d @ T) * T)
            t = t / np.linalg.norm(t) * ang           # log map of the sphere at T
            assert abs(t @ cinv @ t - q) < 1e-8 * q


def test_foe_region_absent_unbounded_or_refused():
    cov = np.zeros((5, 5))
    assert viz.foe_region(_motion(cov=None), CAM) is None
    assert viz.foe_region(_motion(cov=cov), CAM) is None               # issue 11 not filled
    cov[0, 0] = cov[1, 1] = 1e-4
    assert viz.foe_region(_motion(cov=cov, flags=0x02), CAM) is None   # no translation
    # T nearly parallel to the image plane and 5 degrees of uncertainty: the region
    # holds directions with T_z <= 0, the FOE may be at infinity
    wide = np.zeros((5, 5))
    wide[0, 0] = wide[1, 1] = math.radians(5.0) ** 2
    lateral = viz.foe_region(_motion(T=(1.0, 0.0, 0.05), cov=wide), CAM)
    assert lateral.shape == (0, 2)
    bad = _motion(cov=cov)
    bad = dataclasses.replace(bad, tangent=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="not an orthonormal basis"):
        viz.foe_region(bad, CAM)
    with pytest.raises(ValueError, match="level must be in"):
        viz.foe_region(_motion(cov=cov), CAM, level=1.0)


def test_depth_range_follows_the_inliers():
    """The colour range is set by the inliers' finite positive depths alone:
    rejected pixels with absurd depths, negative and NaN depths do not move
    it; with nothing usable it is (0, 1)."""
    rng = np.random.default_rng(3)
    z = rng.uniform(2.0, 4.0, (H, W))
    use = np.ones((H, W), bool)
    use[:10] = False
    z[:10] = 1e6                                  # the rejected band
    z[20, :5] = -3.0
    z[21, :5] = np.nan
    lo, hi = viz.depth_range(z, use)
    ok = use & np.isfinite(z) & (z > 0)
    assert (lo, hi) == tuple(np.percentile(z[ok], [2, 98]))
    assert 2.0 <= lo < hi <= 4.0
    assert viz.depth_range(np.full((4, 4), np.nan)) == (0.0, 1.0)
    lo, hi = viz.depth_range(np.full((4, 4), 5.0))
    assert lo == 5.0 and hi > lo


# ---------------------------------------------------------------- figures
def _images(ax):
    return [im.get_array() for im in ax.get_images()]


def _painted(ax, colour):
    """The pixels one overlay layer of ``ax`` paints in ``colour``."""
    import matplotlib.colors as mcolors

    want = np.round(np.array(mcolors.to_rgba(colour)) * 255)
    for arr in _images(ax):
        arr = np.asarray(arr)
        if arr.ndim == 3 and arr.shape[2] == 4 and arr.dtype == np.uint8:
            hit = np.all(arr == want, axis=2)
            if hit.any() and np.all(arr[~hit][:, 3] == 0):
                return hit
    return np.zeros(0, bool)


@pytest.fixture(scope="module")
def robust_case(ctx):
    """A general-motion scene with a block moving on its own, estimated with
    Tukey IRLS: weights reject the block."""
    rng = np.random.default_rng(5)
    depth = ref.random_depth(rng, W, H, 2.0, 6.0)
    flow = ref.motion_field(W, H, CAM, T_TRUE, OMEGA_TRUE, depth).astype(np.float32)
    flow[40:60, 10:35] = (3.0, -2.0)                 # an independent mover
    flow[5:8, 70:80] = np.nan                        # invalid flow
    mask = np.ones((H, W), bool)
    mask[:, 88:] = False                             # a masked strip
    with ctx.plan(W, H, CAM) as plan:
        m = plan.estimate(flow, method="bh-general", mask=mask, robust="tukey")
        z = plan.depth(flow, m, mask=mask)
    assert m.weights is not None and ref.angle(m.T, T_TRUE) < 1e-3
    return flow, mask, m, z


def test_figure_marks_masked_invalid_and_rejected_pixels(robust_case):
    pytest.importorskip("matplotlib")
    flow, mask, m, z = robust_case
    frame = np.random.default_rng(1).uniform(0, 255, (H, W))
    fig = viz.motion_figure(flow, m, CAM, depth=z, frame=frame, mask=mask, robust="tukey")
    axes = [ax for ax in fig.axes if ax.get_images() and ax.get_title()]
    titles = [ax.get_title() for ax in axes]
    assert len(axes) == 4, titles
    assert titles[0].startswith("derotated flow u − BΩ on the frame")
    assert "Middlebury" in titles[1] and "relative depth" in titles[2]
    assert titles[3] == "robust weights (tukey)"
    invalid = ~flowmotion.io.flow_valid(flow) & mask
    rejected = mask & flowmotion.io.flow_valid(flow) & ~(m.weights >= 0.5)
    assert rejected[40:60, 10:35].mean() > 0.9
    for ax in axes:                                  # every panel: the same marks
        assert np.array_equal(_painted(ax, viz._INVALID), invalid)
        assert np.array_equal(_painted(ax, viz._MASKED["facecolor"]), ~mask)
        assert any(getattr(c, "hatches", None) == ["////"] for c in ax.collections)
    assert np.array_equal(_painted(axes[2], viz._REJECTED), rejected)
    # the depth colours: the inliers' 2-98% range, the rejected block not in it
    depth_im = axes[2].get_images()[0]
    lo, hi = viz.depth_range(z, mask & flowmotion.io.flow_valid(flow) & ~rejected)
    assert (depth_im.norm.vmin, depth_im.norm.vmax) == (lo, hi)
    assert np.ma.getmaskarray(depth_im.get_array())[rejected].all()
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    for words in ("focus of expansion", "rejected by the robust fit", "masked out",
                  "invalid flow"):
        assert any(words in t for t in legend), legend
    # arrows: one per grid point on a usable pixel, the rejected ones red
    quivers = [c for c in axes[0].collections if c.__class__.__name__ == "Quiver"]
    step = max(4, round(max(W, H) / 24))
    rows, cols = np.meshgrid(np.arange(step // 2, H, step), np.arange(step // 2, W, step),
                             indexing="ij")
    use = mask & flowmotion.io.flow_valid(flow)
    assert sum(q.N for q in quivers) == int(use[rows, cols].sum())
    assert quivers[1].N == int(rejected[rows, cols].sum())
    suptitle = fig._suptitle.get_text()
    assert "bh-general + robust tukey, general model" in suptitle
    assert "camera fx 100, fy 110, cx 50.5, cy 33.5 px" in suptitle


def test_figure_draws_the_foe_region_only_with_a_covariance(scene):
    pytest.importorskip("matplotlib")
    flow, depth = scene
    cov = np.zeros((5, 5))
    fig = viz.motion_figure(flow, _motion(cov=cov), CAM)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any("region" in t for t in legend) and "±" not in fig._suptitle.get_text()
    cov[0, 0] = cov[1, 1] = math.radians(1.0) ** 2
    m = _motion(cov=cov, T_sigma_deg=math.sqrt(2.0))
    fig = viz.motion_figure(flow, m, CAM)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "95% region of the FOE" in legend
    assert "T = (0.1952, -0.0976, 0.9759) ± 1.4°" in fig._suptitle.get_text()
    region = viz.foe_region(m, CAM)
    lines = [ln for ln in fig.axes[0].get_lines() if len(ln.get_xdata()) == len(region)]
    assert len(lines) == 2                            # white on black
    np.testing.assert_array_equal(lines[0].get_xydata(), region)
    # unbounded: said in the legend, nothing drawn
    wide = np.zeros((5, 5))
    wide[0, 0] = wide[1, 1] = math.radians(20.0) ** 2
    fig = viz.motion_figure(flow, _motion(T=(1.0, 0.0, 0.2), cov=wide), CAM)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("FOE unbounded" in t for t in legend), legend


def test_figure_without_translation_or_frame(scene):
    pytest.importorskip("matplotlib")
    flow, _ = scene
    rot = _motion(T=(0.0, 0.0, 1.0), flags=0x02)
    rot = dataclasses.replace(rot, T=np.zeros(3), model="rotation", method="bh-rotation")
    fig = viz.motion_figure(flow, rot, CAM)
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert len(axes) == 1 and "on the flow colours" in axes[0].get_title()
    assert "FOE" not in axes[0].get_title() and "T =" not in fig._suptitle.get_text()
    assert "bh-rotation, rotation model: Ω = " in fig._suptitle.get_text()
    weak = dataclasses.replace(_motion(), flags=0x03 | 0x40 | 0x04)
    text = viz.motion_figure(flow, weak, CAM)._suptitle.get_text()
    assert "weak translation: T is not determined" in text and "ambiguous" in text
    with pytest.raises(ValueError, match="frame must be an image of the flow's size 96x72"):
        viz.motion_figure(flow, _motion(), CAM, frame=np.zeros((H, W + 1)))
    with pytest.raises(ValueError, match="mask must have the flow's shape"):
        viz.motion_figure(flow, _motion(), CAM, mask=np.ones((H + 1, W), bool))
    with pytest.raises(ValueError, match="step must be a positive whole number"):
        viz.motion_figure(flow, _motion(), CAM, step=0)


@pytest.mark.parametrize("name, magic", [("p.JPG", b"\xff\xd8\xff"), ("p.jpeg", b"\xff\xd8\xff"),
                                         ("p.png", b"\x89PNG"), ("p.svg", b"<?xml"),
                                         ("p.tif", b"II*\x00"), ("p.webp", b"RIFF")])
def test_plot_motion_writes_the_format_of_the_name(scene, tmp_path, name, magic):
    pytest.importorskip("matplotlib")
    flow, _ = scene
    viz.plot_motion(tmp_path / name, flow, _motion(), CAM, dpi=30)
    assert (tmp_path / name).read_bytes().startswith(magic)
    if magic == b"\xff\xd8\xff":
        img = fio.read_image(tmp_path / name)
        assert img.ndim == 3 and img.shape[2] == 3       # JPEG: RGB, no alpha


def test_plot_motion_refuses_an_unknown_format_before_drawing(scene, tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    flow, _ = scene
    monkeypatch.setattr(viz, "motion_figure", lambda *a, **k: 1 / 0)
    with pytest.raises(ValueError, match="cannot write a figure as 'bmpx'"):
        viz.plot_motion(tmp_path / "p.bmpx", flow, _motion(), CAM)
    assert viz.figure_format("a.JPEG") == "jpeg" and viz.figure_format("a") == "png"
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------- command line
@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Two frames of a textured plane the camera approaches (FOE at the
    principal point), and the flow between them as .flo."""
    from test_cli import _textured_frames

    d = tmp_path_factory.mktemp("plot")
    f0, f1 = _textured_frames(2)
    fio.write_pnm(d / "f0.pgm", f0)
    fio.write_pnm(d / "f1.pgm", f1)
    fio.write_flo(d / "f.flo", np.zeros(f0.shape + (2,), np.float32) + (0.6, 0.3))
    return d, f0.shape


def test_cli_plot_two_frames(capsys, frames):
    pytest.importorskip("matplotlib")
    d, shape = frames
    out_file = d / "two.jpg"
    status, out, err = run(capsys, "plot", d / "f0.pgm", d / "f1.pgm", "--fx", "100",
                           "--method", "bh-translation", "--alpha", "0.2", "-o", out_file,
                           "--dpi", "40", "--step", "6")
    assert status == 0, err
    assert out.strip() == f"wrote {out_file}"
    assert out_file.read_bytes().startswith(b"\xff\xd8\xff")


def test_cli_plot_flow_with_its_frame(capsys, frames, monkeypatch):
    pytest.importorskip("matplotlib")
    d, shape = frames
    seen = {}
    real = viz.motion_figure

    def spy(flow, motion, camera, **kw):
        seen.update(kw)
        return real(flow, motion, camera, **kw)

    monkeypatch.setattr(viz, "motion_figure", spy)
    status, _, err = run(capsys, "plot", d / "f.flo", "--frame", d / "f0.pgm", "--fx", "100",
                         "--method", "bh-translation", "-o", d / "one.png", "--dpi", "40")
    assert status == 0, err
    assert seen["frame"].shape == shape and seen["title"] == "f.flo"
    np.testing.assert_array_equal(seen["frame"], fio.read_gray(d / "f0.pgm"))


@pytest.mark.parametrize("argv, words", [
    (["{d}/f0.pgm", "{d}/f1.pgm", "{d}/f1.pgm"], "plot takes one flow file or two frames, "
                                                 "got 3 inputs"),
    (["{d}/f.flo", "{d}/f0.pgm"], "is a flow file: plot takes one flow file (its frame with "
                                  "--frame IMG) or two frames"),
    (["{d}/f0.pgm", "{d}/f1.pgm", "--frame", "{d}/f0.pgm"], "--frame goes with a flow file"),
    (["{d}/f.flo", "--alpha", "0.3"], "--alpha goes with two frames, not with a flow file"),
    (["{d}/f.flo", "--dpi", "0"], "--dpi: expected a whole number from 10 to 1200, got 0"),
    (["{d}/f.flo", "--step", "0"], "--step: expected a positive whole number of pixels"),
    (["{d}/f.flo", "-o", "{d}/x.bmpx"], "cannot write a figure as 'bmpx'; expected one of"),
    (["{d}/f.flo", "--frame", "{d}/small.pgm"], "cannot use the frame '{d}/small.pgm': it is "
                                                "8x8, the flow"),
])
def test_cli_plot_refusals(capsys, frames, monkeypatch, argv, words):
    """Each refused before any estimate (Plan.estimate would raise) and with
    no picture written."""
    pytest.importorskip("matplotlib")
    d, _ = frames
    fio.write_pnm(d / "small.pgm", np.zeros((8, 8), np.uint8))
    monkeypatch.setattr(flowmotion.Plan, "estimate", lambda *a, **k: 1 / 0)
    argv = [a.replace("{d}", str(d)) for a in argv]
    if "-o" not in argv:
        argv += ["-o", str(d / "refused.png")]
    status, out, err = run(capsys, "plot", *argv, "--fx", "100")
    assert status == 2 and out == "", err
    assert words.replace("{d}", str(d)) in one_line_error(err)
    assert not (d / "refused.png").exists() and not (d / "x.bmpx").exists()


def test_experiments_refuse_a_plot_format_before_the_run(capsys, monkeypatch, tmp_path):
    """`python -m flowmotion.experiments NAME --plot x.bmpx` ran the whole
    experiment (20-45 s) before save_figure refused the name."""
    pytest.importorskip("matplotlib")
    from flowmotion import experiments

    monkeypatch.setitem(experiments.EXPERIMENTS, "earnshaw-table1", lambda args: 1 / 0)
    with pytest.raises(SystemExit) as exc:
        experiments.main(["earnshaw-table1", "--plot", str(tmp_path / "t1.bmpx")])
    assert exc.value.code == 2
    assert "--plot: " in capsys.readouterr().err and not list(tmp_path.iterdir())


def test_large_fields_are_shown_sampled_without_losing_marks():
    """A field far larger than the panel is drawn from every k-th pixel (1.5
    field pixels per picture pixel), yet one invalid pixel or a one-pixel
    masked column still shows, in the full image's coordinates."""
    pytest.importorskip("matplotlib")
    w, h = 1000, 700
    cam = flowmotion.Camera(800.0, 800.0, 499.5, 349.5)
    depth = np.full((h, w), 4.0)
    flow = ref.motion_field(w, h, cam, T_TRUE, OMEGA_TRUE, depth).astype(np.float32)
    flow[333, 517] = np.nan
    mask = np.ones((h, w), bool)
    mask[:, 901] = False
    fig = viz.motion_figure(flow, _motion(), cam, mask=mask, dpi=40)
    ax = fig.axes[0]
    k = math.ceil(1000 / (1.5 * 4.4 * 40))
    assert k == 4
    invalid = _painted(ax, viz._INVALID)
    assert invalid.shape == (math.ceil(h / k), math.ceil(w / k))
    assert np.argwhere(invalid).tolist() == [[333 // k, 517 // k]]
    masked = _painted(ax, viz._MASKED["facecolor"])
    assert np.argwhere(masked.any(axis=0)).ravel().tolist() == [901 // k]
    assert ax.get_images()[0].get_extent() == [-0.5, k * math.ceil(w / k) - 0.5,
                                               k * math.ceil(h / k) - 0.5, -0.5]
    assert ax.get_xlim() == (-0.5, w - 0.5) and ax.get_ylim() == (h - 0.5, -0.5)


def test_figure_argument_checks(scene):
    pytest.importorskip("matplotlib")
    flow, _ = scene
    for kwargs, words in (({"max_flow": -1.0}, "max_flow must be a positive number"),
                          ({"level": 0.0}, "level must be in (0, 1)"),
                          ({"dpi": 0}, "dpi must be a number from 10 to 1200"),
                          ({"weights": np.ones((H, W + 1))}, "weights must have the flow's"),
                          ({"depth": np.ones((H + 1, W))}, "depth must have the flow's")):
        with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
            viz.motion_figure(flow, _motion(), CAM, **kwargs)
    translation = dataclasses.replace(_motion(omega=np.zeros(3)), flags=0x01)
    fig = viz.motion_figure(flow, translation, CAM)
    assert fig.axes[0].get_title().startswith("flow (the method assumes no rotation)")


def test_figure_foe_outside_and_a_flow_the_rotation_explains():
    """An FOE outside the image gets an arrow at the border and a legend entry
    saying so; when the rotation explains the flow the residue is drawn on
    the flow's own scale, not blown up to fill the grid."""
    pytest.importorskip("matplotlib")
    depth = np.full((H, W), 3.0)
    T = ref.unit((1.0, 0.1, 0.3))
    flow = ref.motion_field(W, H, CAM, T, OMEGA_TRUE, depth)
    fig = viz.motion_figure(flow, _motion(T=T), CAM)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["towards the FOE, outside the image"]
    assert "outside: the white arrow points to it" in fig.axes[0].get_title()
    only_rotation = ref.motion_field(W, H, CAM, (0.0, 0.0, 0.0), OMEGA_TRUE, depth)
    rot = dataclasses.replace(_motion(flags=0x02), T=np.zeros(3), model="rotation")
    fig = viz.motion_figure(only_rotation, rot, CAM)
    title = fig.axes[0].get_title().replace("\n", " ")
    assert "on the flow's scale (the rotation explains it)" in title
    gain = float(re.search(r"arrows x([0-9.e+-]+)", title).group(1))
    step = max(4, round(max(W, H) / 24))
    mags = np.hypot(only_rotation[..., 0], only_rotation[..., 1])
    rows, cols = np.meshgrid(np.arange(step // 2, H, step), np.arange(step // 2, W, step),
                             indexing="ij")
    assert gain == pytest.approx(0.9 * step / np.percentile(mags[rows, cols], 90), rel=1e-2)
