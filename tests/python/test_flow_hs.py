"""Horn & Schunck optical flow (flowmotion.flow): a known translation of a
smooth texture is recovered in the library's convention, every bad input is
refused with a message naming what was expected, 40-60 pixel motions
(translations, a zoom and rotation, a real stereo pair) are followed with the
defaults (issue 11) and a motion beyond the pyramid's reach is warned of,
and on Yosemite yos09 -> yos10 the average angular error on the ground is at
most 2.33 degrees (the figure before issue 11)."""
import warnings

import numpy as np
import pytest

import flowmotion
from flowmotion import flow as fmflow
from flowmotion.synth import moved_texture_pair
from flowmotion._flowmotion_cffi import ffi, lib

from conftest import YOSEMITE


def texture(shape, rng, shift=(0.0, 0.0), waves=12):
    """A sum of random plane waves (periods 6..30 px) sampled exactly at
    (col - du, row - dv): frame1 = texture(shift=d) moved by d from frame0."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = cols - shift[0], rows - shift[1]
    out = np.zeros(shape)
    for _ in range(waves):
        period = rng.uniform(6, 30)
        theta = rng.uniform(0, 2 * np.pi)
        k = 2 * np.pi / period
        out += rng.uniform(0.5, 1.5) * np.sin(k * np.cos(theta) * x + k * np.sin(theta) * y
                                              + rng.uniform(0, 2 * np.pi))
    return out


def pair(shape, shift, seed=5):
    f0 = texture(shape, np.random.default_rng(seed))
    f1 = texture(shape, np.random.default_rng(seed), shift=shift)
    return f0, f1


def end_point_error(flow, truth, mask):
    return float(np.hypot(flow[..., 0] - truth[..., 0], flow[..., 1] - truth[..., 1])[mask].mean())


def interior_error(flow, shift, border=8):
    inner = flow[border:-border, border:-border]
    return np.hypot(inner[..., 0] - shift[0], inner[..., 1] - shift[1])


# ---- synthetic translations -------------------------------------------------

@pytest.mark.parametrize("shift", [(0.7, -0.4), (2.6, 1.9), (-4.2, 3.1)])
def test_translation_recovered(ctx, shift):
    f0, f1 = pair((90, 120), shift)
    flow = fmflow.horn_schunck(f0, f1, context=ctx)
    assert flow.shape == (90, 120, 2) and flow.dtype == np.float32
    err = interior_error(flow, shift)
    assert err.mean() < 0.03, err.mean()
    assert err.max() < 0.15, err.max()


@pytest.mark.parametrize("shape", [(53, 37), (41, 130), (17, 9)])
def test_odd_sizes(ctx, shape):
    # odd widths and heights, rows that are not a multiple of the 8 / 16
    # pixels the vector kernels handle per work-item, a single level (17 x 9)
    shift = (0.8, 0.45)
    f0, f1 = pair(shape, shift, seed=11)
    flow = fmflow.horn_schunck(f0, f1, context=ctx)
    border = 3 if min(shape) < 20 else 8
    assert interior_error(flow, shift, border=border).mean() < 0.06


def test_direction_convention(ctx):
    # frame1(x) = frame0(x - d): content moves right by 2 and down by 1, so
    # u = +2 (right) and v = +1 (down), as in the .flo convention
    f0, f1 = pair((64, 80), (2.0, 1.0))
    flow = fmflow.horn_schunck(f0, f1, context=ctx)
    u, v = np.median(flow[..., 0]), np.median(flow[..., 1])
    assert abs(u - 2.0) < 0.05 and abs(v - 1.0) < 0.05
    back = fmflow.horn_schunck(f1, f0, context=ctx)
    assert abs(np.median(back[..., 0]) + 2.0) < 0.05


def test_intensity_scale_and_dtypes_do_not_matter(ctx):
    f0, f1 = pair((64, 96), (1.3, -0.8))
    ref = fmflow.horn_schunck(f0, f1, context=ctx)
    scaled = fmflow.horn_schunck(1000 * f0 + 7, 1000 * f1 + 7, context=ctx)
    np.testing.assert_allclose(scaled, ref, atol=2e-3)
    # uint8 frames (quantised) still give the shift, and Fortran order is fine
    lo, hi = min(f0.min(), f1.min()), max(f0.max(), f1.max())
    q0 = np.round(255 * (f0 - lo) / (hi - lo)).astype(np.uint8)
    q1 = np.round(255 * (f1 - lo) / (hi - lo)).astype(np.uint8)
    quant = fmflow.horn_schunck(np.asfortranarray(q0), q1, context=ctx)
    assert interior_error(quant, (1.3, -0.8)).mean() < 0.05
    # lists are accepted too
    assert fmflow.horn_schunck(q0.tolist(), q1.tolist(), context=ctx).shape == (64, 96, 2)


def test_identical_and_constant_frames_give_zero_flow(ctx):
    f0, _ = pair((40, 50), (0, 0))
    assert np.abs(fmflow.horn_schunck(f0, f0, context=ctx)).max() < 1e-4
    flat = np.full((40, 50), 3.0)
    assert np.all(fmflow.horn_schunck(flat, flat, context=ctx) == 0)


def test_plan_reuse_is_deterministic(ctx):
    f0, f1 = pair((48, 64), (1.5, 0.5))
    with fmflow.FlowPlan(ctx, 64, 48) as fp:
        a = fp.run(f0, f1)
        fp.run(f1, f0)
        b = fp(f0, f1)
        assert fp.levels_used == 3  # 64x48 -> 32x24 -> 16x12 (-> 8x6 is too small)
        assert "FlowPlan 64x48" in repr(fp)
    assert np.array_equal(a, b)
    assert "closed" in repr(fp)
    with pytest.raises(ValueError, match="closed"):
        fp.run(f0, f1)


def test_options_change_the_result(ctx):
    f0, f1 = pair((48, 64), (1.5, 0.5))
    base = fmflow.horn_schunck(f0, f1, context=ctx)
    for opts in ({"alpha": 0.5}, {"levels": 1}, {"iterations": 3}, {"warps": 1},
                 {"median": 0}, {"median": 3}, {"omega": 1.0}, {"alpha_level_factor": 1.0},
                 {"smooth_eps": 0}, {"smooth_eps": 0.5}, {"data_eps": 0}, {"data_eps": 0.2},
                 {"symmetric": False}):
        other = fmflow.horn_schunck(f0, f1, context=ctx, **opts)
        assert not np.array_equal(other, base), opts


def test_defaults_match_the_c_library():
    o = ffi.new("fm_hs_options *")
    lib.fm_hs_options_init(o)
    # symmetric: two runs of the C plan, done in Python (flow.symmetric_flow)
    c_names = [name for name in fmflow.DEFAULTS if name != "symmetric"]
    c = {name: getattr(o, name) for name in c_names}
    assert c.pop("levels") == 0 and fmflow.DEFAULTS["levels"] is None  # 0 = automatic
    assert c == pytest.approx({k: fmflow.DEFAULTS[k] for k in c_names if k != "levels"})


def test_default_context_is_used():
    f0, f1 = pair((32, 32), (0.5, 0.5))
    flow = flowmotion.flow.horn_schunck(f0, f1)
    assert interior_error(flow, (0.5, 0.5), border=6).mean() < 0.05


def test_closing_the_context_closes_its_flow_plans():
    with flowmotion.Context() as c:
        fp = fmflow.FlowPlan(c, 16, 16)
    assert fp._ptr is None
    with pytest.raises(ValueError, match="Context is closed"):
        fmflow.FlowPlan(c, 16, 16)


# ---- bad inputs ------------------------------------------------------------

def test_bad_frames(ctx):
    good = np.zeros((20, 30), np.float32)
    with pytest.raises(ValueError, match="2-D"):
        fmflow.horn_schunck(np.zeros(30), good, context=ctx)
    with pytest.raises(ValueError, match="colour images to grey"):
        fmflow.horn_schunck(np.zeros((20, 30, 3)), good, context=ctx)
    with pytest.raises(ValueError, match="same shape"):
        fmflow.horn_schunck(good, np.zeros((20, 31)), context=ctx)
    bad = good.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"frame1 must be finite, but pixel \(row 3, column 4\)"):
        fmflow.horn_schunck(good, bad, context=ctx)
    bad[3, 4] = np.inf
    with pytest.raises(ValueError, match="frame0 must be finite"):
        fmflow.horn_schunck(bad, good, context=ctx)
    with pytest.raises(ValueError, match="out of float32 range"):
        fmflow.horn_schunck(np.full((20, 30), 1e300), good, context=ctx)
    with pytest.raises(TypeError, match="real-valued grey image"):
        fmflow.horn_schunck(good.astype(complex), good, context=ctx)
    with pytest.raises(TypeError, match="real-valued grey image"):
        fmflow.horn_schunck(np.zeros((20, 30), bool), good, context=ctx)
    with pytest.raises(TypeError, match="real-valued grey image"):
        fmflow.horn_schunck([["a"] * 30] * 20, good, context=ctx)
    with pytest.raises(ValueError, match="at least 8 x 8 pixels, got width=7 height=20"):
        fmflow.horn_schunck(np.zeros((20, 7)), np.zeros((20, 7)), context=ctx)
    with pytest.raises(TypeError, match="flowmotion.Context"):
        fmflow.horn_schunck(good, good, context="cpu")


@pytest.mark.parametrize("opts, exc, match", [
    ({"alpha": 0}, ValueError, r"alpha must be in \[1e-6, 1e6\]"),
    ({"alpha": 1e-100}, ValueError, "alpha must be in"),
    ({"alpha": float("nan")}, ValueError, "alpha"),
    ({"alpha": "big"}, TypeError, "alpha must be a number"),
    ({"levels": 0}, ValueError, r"levels must be in 1..16, got 0 \(or None: the automatic"),
    ({"levels": 17}, ValueError, "levels must be in 1..16, got 17"),
    ({"levels": 2.0}, TypeError, r"levels must be an integer, got 2.0 \(or None"),
    ({"levels": True}, TypeError, "levels must be an integer"),
    ({"alpha_level_factor": 0.2}, ValueError, r"alpha_level_factor must be in \[0.25, 4\]"),
    ({"alpha_level_factor": None}, TypeError, "alpha_level_factor must be a number"),
    ({"smooth_eps": -1}, ValueError, r"smooth_eps must be 0 .* or in \[1e-4, 1e4\]"),
    ({"smooth_eps": 1e-5}, ValueError, "smooth_eps must be 0"),
    ({"data_eps": float("inf")}, ValueError, "data_eps must be 0"),
    ({"data_eps": "0.02"}, TypeError, "data_eps must be a number"),
    ({"iterations": 0}, ValueError, "iterations"),
    ({"warps": 0}, ValueError, "warps"),
    ({"median": 4}, ValueError, "median must be 0 \\(off\\), 3 or 5"),
    ({"omega": 2.0}, ValueError, "omega .* must be in \\(0, 2\\)"),
])
def test_bad_options(ctx, opts, exc, match):
    good = np.zeros((20, 30), np.float32)
    with pytest.raises(exc, match=match):
        fmflow.horn_schunck(good, good, context=ctx, **opts)
    with pytest.raises(exc, match=match):
        fmflow.FlowPlan(ctx, 30, 20, **opts)


def test_plan_shape_and_argument_errors(ctx):
    with pytest.raises(TypeError, match="flowmotion.Context"):
        fmflow.FlowPlan(None, 30, 20)
    with pytest.raises(TypeError, match="width must be an integer"):
        fmflow.FlowPlan(ctx, 30.0, 20)
    with pytest.raises(ValueError, match="at least 8 x 8"):
        fmflow.FlowPlan(ctx, 30, 3)
    with pytest.raises(TypeError, match="unexpected keyword"):
        fmflow.FlowPlan(ctx, 30, 20, sigma=2)
    with fmflow.FlowPlan(ctx, 30, 20) as fp:
        with pytest.raises(ValueError, match=r"frame0 has shape \(20, 31\) but the plan is "
                                             r"for \(height, width\) = \(20, 30\)"):
            fp.run(np.zeros((20, 31)), np.zeros((20, 31)))
        with pytest.raises(ValueError, match="frame1 has shape"):
            fp.run(np.zeros((20, 30)), np.zeros((30, 20)))


# ---- Yosemite ----------------------------------------------------------------

def read_pgm(path):
    """Binary PGM (P5, 8-bit) without comments, as in ../shared/data/yosemite."""
    data = path.read_bytes()
    magic, w, h, maxval, body = data.split(maxsplit=4)
    assert magic == b"P5" and int(maxval) == 255
    w, h = int(w), int(h)
    return np.frombuffer(body[: w * h], np.uint8).reshape(h, w)


def angular_error_deg(flow, gt, mask):
    """Barron, Fleet & Beauchemin (1994): the angle between (u, v, 1) and
    (u_gt, v_gt, 1), averaged over the mask."""
    u, v = flow[..., 0][mask].astype(np.float64), flow[..., 1][mask].astype(np.float64)
    a, b = gt[..., 0][mask].astype(np.float64), gt[..., 1][mask].astype(np.float64)
    cos = (u * a + v * b + 1) / np.sqrt((u * u + v * v + 1) * (a * a + b * b + 1))
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def test_yosemite_average_angular_error(ctx, yosemite):
    gt, ground, _ = yosemite
    f9 = YOSEMITE / "frames" / "yos09.pgm"
    f10 = YOSEMITE / "frames" / "yos10.pgm"
    if not f9.exists() or not f10.exists():
        pytest.skip("../shared/data/yosemite/frames is not present")
    frame9, frame10 = read_pgm(f9), read_pgm(f10)
    assert frame9.shape == gt.shape[:2]
    flow = fmflow.horn_schunck(frame9, frame10, context=ctx)
    aae = angular_error_deg(flow, gt, ground)
    print(f"Yosemite yos09 -> yos10, ground pixels: AAE {aae:.3f} deg")
    # the defaults before issue 11 gave 2.33; Charbonnier terms 2.17; symmetric 2.04
    assert aae <= 2.15
    one_way = angular_error_deg(fmflow.horn_schunck(frame9, frame10, context=ctx,
                                                    symmetric=False), gt, ground)
    print(f"  one way (symmetric=False): AAE {one_way:.3f} deg")
    assert one_way <= 2.33
    # the convention matters: the reversed pair is far off
    assert angular_error_deg(fmflow.horn_schunck(frame10, frame9, context=ctx), gt,
                             ground) > 20
    # one way without the median filter, or with Horn & Schunck's squares, still
    # under 3 (symmetric without the median filter: 3.05)
    assert angular_error_deg(fmflow.horn_schunck(frame9, frame10, context=ctx, median=0,
                                                 symmetric=False), gt, ground) <= 3.0
    assert angular_error_deg(fmflow.horn_schunck(frame9, frame10, context=ctx, smooth_eps=0,
                                                 data_eps=0, symmetric=False),
                             gt, ground) <= 3.0


# ---- large motion (issue 11) ---------------------------------------------------

SHAPE = (240, 320)


@pytest.mark.parametrize("seed, shift", [(21, (42.0, -27.5)), (22, (-53.4, 11.8)),
                                         (23, (9.3, 49.1)), (24, (-38.2, -41.0))])
def test_large_translation_followed_by_default(ctx, seed, shift):
    f0, f1, truth, inside = moved_texture_pair(SHAPE, seed, shift=shift)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no FlowWarning at the automatic depth
        with fmflow.FlowPlan(ctx, SHAPE[1], SHAPE[0]) as fp:
            flow = fp.run(f0, f1)
            report = fp.last_report
    epe = end_point_error(flow, truth, inside)
    print(f"shift {shift}: mean end-point error {epe:.3f} px; {report}")
    assert epe <= 3.0  # issue 11's bound (measured 0.01 px)
    assert report.levels == report.levels_auto == 6 and report.reach == 128
    assert report.flags == frozenset() and not report.suspect
    assert report.max_flow == pytest.approx(np.hypot(*shift), rel=0.2)


@pytest.mark.parametrize("zoom, rot_deg, shift", [(1.275, 0.0, (0, 0)), (1.0, 15.8, (0, 0)),
                                                  (0.85, -9.0, (6.0, -4.0))])
def test_zoom_and_rotation_reaching_60_px(ctx, zoom, rot_deg, shift):
    f0, f1, truth, inside = moved_texture_pair(SHAPE, 31, shift=shift, zoom=zoom, rot_deg=rot_deg)
    reach = np.hypot(truth[..., 0], truth[..., 1]).max()
    assert 40 <= reach <= 60  # at the corners
    flow = fmflow.horn_schunck(f0, f1, context=ctx)
    epe = end_point_error(flow, truth, inside)
    print(f"zoom {zoom}, rotation {rot_deg} deg (up to {reach:.0f} px): mean end-point "
          f"error {epe:.3f} px")
    assert epe <= 3.0  # measured 0.1-0.2 px


def test_too_few_levels_warn(ctx):
    f0, f1, truth, inside = moved_texture_pair(SHAPE, 21, shift=(42.0, -27.5))
    with fmflow.FlowPlan(ctx, SHAPE[1], SHAPE[0], levels=3) as fp:
        assert fp.last_report is None
        with pytest.warns(fmflow.FlowWarning, match=r"near the ~16 px that 3 pyramid levels "
                          r"follow; levels=3 was given, the automatic depth for this size is "
                          r"6 \(levels=None\)") as record:
            flow = fp.run(f0, f1)
        report = fp.last_report
    assert record[0].filename == __file__  # points at the caller
    assert end_point_error(flow, truth, inside) > 3  # lost: what the warning is for
    assert report.flags == {"near_reach", "few_levels"} and report.suspect
    assert report.levels == 3 and report.levels_auto == 6 and report.reach == 16
    assert report.near_fraction > 0.5
    assert "near_reach" in repr(report)
    # through horn_schunck too, and a small motion at few levels does not warn
    with pytest.warns(fmflow.FlowWarning, match="levels=3 was given"):
        fmflow.horn_schunck(f0, f1, levels=3, context=ctx)
    g0, g1, _, _ = moved_texture_pair(SHAPE, 21, shift=(1.5, -0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with fmflow.FlowPlan(ctx, SHAPE[1], SHAPE[0], levels=3) as fp:
            fp.run(g0, g1)
            assert fp.last_report.flags == {"few_levels"} and not fp.last_report.suspect


def test_small_frames_cannot_have_more_levels(ctx):
    # 64 x 48 reaches 3 levels only (reach 16 px): a 10 px motion is near it,
    # whether 5 levels were asked for or the depth is automatic
    f0, f1, _, _ = moved_texture_pair((48, 64), 25, shift=(10.0, 3.0))
    for levels in (5, None):
        with pytest.warns(fmflow.FlowWarning, match="near the ~16 px that 3 pyramid levels "
                          "follow; the pyramid is as deep as this frame size allows"):
            fmflow.horn_schunck(f0, f1, context=ctx, levels=levels)


def test_stereo_motorcycle(ctx):
    """A real stereo pair with ground truth (Middlebury 2014's Motorcycle, as
    shipped by scikit-image): disparities 7-60 px (median 39); the flow of
    the left image towards the right one is (-disparity, 0)."""
    skdata = pytest.importorskip("skimage.data")
    try:
        left, right, disp = skdata.stereo_motorcycle()
    except Exception as exc:  # an install without the bundled files
        pytest.skip(f"skimage.data.stereo_motorcycle unavailable: {exc}")
    grey = np.array([0.299, 0.587, 0.114])
    f0, f1 = left.astype(np.float64) @ grey, right.astype(np.float64) @ grey
    known = np.isfinite(disp)
    d = np.where(known, disp, 0.0)
    known &= np.arange(disp.shape[1])[None, :] - d >= 0  # the match lies inside the image
    truth = np.stack([-d, np.zeros_like(d)], -1)
    flow = fmflow.horn_schunck(f0, f1, context=ctx)
    epe = end_point_error(flow, truth, known)
    print(f"stereo_motorcycle {f0.shape[1]}x{f0.shape[0]}: mean end-point error {epe:.2f} px")
    assert epe <= 3.0  # issue 11's bound (measured 2.76 px; OpenCV DIS medium 2.41)
    # the old default depth (4 levels) loses it, and says so
    with pytest.warns(fmflow.FlowWarning, match="levels=4 was given"):
        old = fmflow.horn_schunck(f0, f1, context=ctx, levels=4)
    assert end_point_error(old, truth, known) > 6


def test_symmetric_flow_of_an_exact_pair_is_the_forward_flow():
    """An affine forward flow F(x) = a + M x and its exact inverse G (frame1
    towards frame0: y + G(y) = x where y = x + F(x)); G is affine, so its
    bilinear samples are exact and (F - G(x + F)) / 2 = F to float32
    rounding; points leading outside keep F."""
    h, w = 40, 56
    a = np.array([3.25, -1.5])
    m = np.array([[0.02, -0.01], [0.015, 0.03]])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([xx, yy], -1)
    fwd = a + pts @ m.T
    inv = np.linalg.inv(np.eye(2) + m)
    back = (pts - a) @ inv.T - pts
    out = fmflow.symmetric_flow(fwd.astype(np.float32), back.astype(np.float32))
    assert out.dtype == np.float32 and out.shape == (h, w, 2)
    lands = pts + fwd
    inside = ((lands[..., 0] >= 0) & (lands[..., 0] <= w - 1) &
              (lands[..., 1] >= 0) & (lands[..., 1] <= h - 1))
    assert 0.5 < inside.mean() < 1
    # float32 inputs: a few ulps of the largest coordinate
    assert np.abs(out - fwd)[inside].max() <= 8 * np.finfo(np.float32).eps * (w + h)
    assert np.array_equal(out[~inside], fwd.astype(np.float32)[~inside])


def test_symmetric_option_and_the_cli_flag(ctx):
    f0, f1 = pair((48, 64), (1.5, -0.75))
    one = fmflow.horn_schunck(f0, f1, context=ctx, symmetric=False)
    with fmflow.FlowPlan(ctx, 64, 48) as fp:
        assert fp.options["symmetric"] is True
        both = fp.run(f0, f1)
        back = fmflow.horn_schunck(f1, f0, context=ctx, symmetric=False)
    np.testing.assert_array_equal(both, fmflow.symmetric_flow(one, back))
    with pytest.raises(TypeError, match="symmetric must be True or False"):
        fmflow.horn_schunck(f0, f1, context=ctx, symmetric="yes")
    from flowmotion import cli
    args = cli._parser().parse_args(["frames", "a.pgm", "b.pgm", "--fx", "50", "--one-way"])
    assert cli._hs_kwargs(args) == {"symmetric": False}
