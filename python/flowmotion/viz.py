"""Pictures of flow and motion: the Middlebury flow colour coding and a
summary figure of one estimate (the derotated flow on the frame with the
focus of expansion and its confidence region, the flow colours, the relative
depth, the robust weights; masked and invalid pixels marked as such).

The colour coding is that of Baker, Scharstein, Lewis, Roth, Black &
Szeliski, "A Database and Evaluation Methodology for Optical Flow" (IJCV
2011), as in their computeColor.m / colorcode.cpp: a 55-colour wheel
(red-yellow 15, yellow-green 6, green-cyan 4, cyan-blue 11, blue-magenta 13,
magenta-red 6) indexed by the direction of (u, v) with saturation growing
with the magnitude, normalised by the largest valid magnitude.  flow_to_color
and the geometry (rotational_flow, derotated_flow, foe_region, depth_range)
need only numpy; motion_figure / plot_motion need matplotlib (imported
lazily; the figures use the Agg canvas, never pyplot's global state)."""
from __future__ import annotations

import math
import os
import textwrap

import numpy as np

from .io import _require, atomic_write, flow_valid

__all__ = ["color_wheel", "flow_to_color", "color_wheel_image", "focus_of_expansion",
           "rotational_flow", "derotated_flow", "foe_region", "depth_range", "motion_figure",
           "plot_motion", "figure_format", "save_figure"]

_SEGMENTS = (("RY", 15), ("YG", 6), ("GC", 4), ("CB", 11), ("BM", 13), ("MR", 6))


def color_wheel() -> np.ndarray:
    """The Middlebury colour wheel, (55, 3) float64 in 0..255 (colorcode.cpp
    makecolorwheel): each segment ramps one channel up or down by
    floor(255 * i / n) while another is held at 255."""
    rows = []
    for name, n in _SEGMENTS:
        ramp = np.floor(255.0 * np.arange(n) / n)
        full = np.full(n, 255.0)
        zero = np.zeros(n)
        r, g, b = {
            "RY": (full, ramp, zero),          # red -> yellow: green rises
            "YG": (255.0 - ramp, full, zero),  # yellow -> green: red falls
            "GC": (zero, full, ramp),          # green -> cyan: blue rises
            "CB": (zero, 255.0 - ramp, full),  # cyan -> blue: green falls
            "BM": (ramp, zero, full),          # blue -> magenta: red rises
            "MR": (full, zero, 255.0 - ramp),  # magenta -> red: blue falls
        }[name]
        rows.append(np.stack([r, g, b], axis=1))
    return np.concatenate(rows, axis=0)


def _compute_color(u, v):
    """computeColor.m for normalised u, v (magnitude 1 = full saturation):
    uint8 (..., 3); NaN input -> black."""
    wheel = color_wheel()
    ncols = wheel.shape[0]
    bad = ~(np.isfinite(u) & np.isfinite(v))
    u = np.where(bad, 0.0, u)
    v = np.where(bad, 0.0, v)
    rad = np.sqrt(u * u + v * v)
    a = np.arctan2(-v, -u) / math.pi              # in [-1, 1]
    fk = (a + 1.0) / 2.0 * (ncols - 1)            # 0 .. ncols-1
    k0 = np.floor(fk).astype(np.int64)
    k1 = k0 + 1
    k1[k1 == ncols] = 0
    f = fk - k0
    out = np.empty(u.shape + (3,), dtype=np.uint8)
    for i in range(3):
        col0 = wheel[k0, i] / 255.0
        col1 = wheel[k1, i] / 255.0
        col = (1.0 - f) * col0 + f * col1
        inside = rad <= 1.0
        col = np.where(inside, 1.0 - rad * (1.0 - col), col * 0.75)  # desaturate to white
        out[..., i] = np.floor(255.0 * col * (~bad))
    return out


def flow_to_color(flow, max_flow: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 Middlebury colour coding of (H, W, 2) flow.  The
    magnitude is divided by ``max_flow`` (default: the largest valid
    magnitude); invalid vectors (NaN, Inf, |value| > 1e9) are black."""
    flow = np.asarray(flow, dtype=np.float64)
    ok = flow_valid(flow)
    u = np.where(ok, flow[..., 0], np.nan)
    v = np.where(ok, flow[..., 1], np.nan)
    if max_flow is None:
        mags = np.sqrt(u[ok] ** 2 + v[ok] ** 2)
        max_flow = float(mags.max()) if mags.size else 0.0
    elif not (max_flow > 0 and math.isfinite(max_flow)):
        raise ValueError(f"max_flow must be a positive number, got {max_flow}")
    scale = max_flow if max_flow > 0 else 1.0
    return _compute_color(u / scale, v / scale)


def color_wheel_image(size: int = 101) -> np.ndarray:
    """(size, size, 4) uint8 RGBA legend: the colour of each flow direction
    at magnitudes up to 1 (transparent outside the unit disc)."""
    r = np.linspace(-1.0, 1.0, size)
    u, v = np.meshgrid(r, r)  # v grows downwards, as in images
    rgb = _compute_color(u, v)
    alpha = np.where(u * u + v * v <= 1.0, 255, 0).astype(np.uint8)
    return np.concatenate([rgb, alpha[..., None]], axis=2)


def focus_of_expansion(T, camera):
    """Image point (column, row) where the translation direction T meets the
    image plane: (cx + fx Tx / Tz, cy + fy Ty / Tz), where the translational
    flow alpha = -U + xW, beta = -V + yW of [BH] eq. 19 vanishes.  None when
    Tz is 0 (the point is at infinity).  For Tz < 0 it is a focus of
    contraction."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (3,) or not np.all(np.isfinite(T)):
        raise ValueError(f"T must be 3 finite numbers, got {T!r}")
    norm = float(np.linalg.norm(T))
    if norm == 0.0 or abs(T[2]) <= 1e-12 * norm:
        return None
    return (camera.cx + camera.fx * T[0] / T[2], camera.cy + camera.fy * T[1] / T[2])


def rotational_flow(omega, camera, width, height) -> np.ndarray:
    """(H, W, 2) float64 flow of the rotation alone, in pixels per frame:
    B Omega of [BH] eq. 8 / [EB] eq. 1, B = [[xy, -(1 + x^2), y], [1 + y^2,
    -xy, -x]] at the normalised coordinates x = (col - cx)/fx, y = (row -
    cy)/fy, scaled back by fx (u) and fy (v)."""
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                             np.arange(height, dtype=np.float64))
    return _rotational_at(omega, camera, cols, rows)


def _rotational_at(omega, camera, cols, rows):
    """B Omega in pixels per frame at the pixels (cols, rows): (..., 2)."""
    w = np.asarray(omega, dtype=np.float64)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"omega must be 3 finite numbers, got {omega!r}")
    x = (np.asarray(cols, dtype=np.float64) - camera.cx) / camera.fx
    y = (np.asarray(rows, dtype=np.float64) - camera.cy) / camera.fy
    bu = x * y * w[0] - (1.0 + x * x) * w[1] + y * w[2]
    bv = (1.0 + y * y) * w[0] - x * y * w[1] - x * w[2]
    return np.stack([camera.fx * bu, camera.fy * bv], axis=-1)


def derotated_flow(flow, motion, camera) -> np.ndarray:
    """(H, W, 2) float64 ``flow - B Omega`` in pixels per frame: what is left
    of the flow after the estimated rotation, (1/Z) A T by the model ([BH]
    eq. 8), which points away from the focus of expansion (towards a focus of
    contraction) along the lines through it.  Invalid vectors (NaN, Inf,
    |value| > 1e9) come back as NaN.  A camera with distortion: the flow is
    resampled onto the pinhole grid first (flowmotion.distortion) and the
    result is in that undistorted image."""
    flow = np.asarray(flow, dtype=np.float64)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (H, W, 2), got {flow.shape}")
    if camera.dist:
        from .distortion import undistort_flow
        flow, camera = undistort_flow(flow, camera).astype(np.float64), camera.pinhole
    height, width = flow.shape[:2]
    out = flow - rotational_flow(motion.omega, camera, width, height)
    out[~flow_valid(flow)] = np.nan
    return out


def _chi2_2(level):
    """Quantile of the chi-square distribution with 2 degrees of freedom:
    P(chi2_2 <= q) = 1 - exp(-q/2) = level."""
    if not (0.0 < level < 1.0):
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    return -2.0 * math.log1p(-level)


def foe_region(motion, camera, level=0.95, n=180):
    """The image of the ``level`` confidence region of T: ``(n, 2)`` points
    (column, row) on its boundary, a closed curve around the focus of
    expansion; ``None`` when ``motion`` carries no covariance of T
    (``motion.cov`` absent or zero over (t1, t2)).  Raises nothing else: if
    the region reaches directions parallel to the image plane (T_z = 0),
    where the FOE goes to infinity, the result is an empty ``(0, 2)`` array.

    The region is the cone d^T C_tt^-1 d <= q of tangent-plane offsets d =
    (t1, t2) of T (``motion.tangent``'s columns e1, e2, radians), with q the
    chi-square (2 degrees of freedom) quantile of ``level`` (5.991 for 0.95);
    each boundary offset is mapped to the direction cos|d| T + sin|d| (E
    d)/|d| on the unit sphere and projected, (cx + fx Tx/Tz, cy + fy Ty/Tz),
    so a wide cone gives its true (not linearised) image."""
    cov = getattr(motion, "cov", None)
    tangent = getattr(motion, "tangent", None)
    if cov is None or tangent is None or not motion.has_translation:
        return None
    ctt = np.asarray(cov, dtype=np.float64)[:2, :2]
    E = np.asarray(tangent, dtype=np.float64)
    if ctt.shape != (2, 2) or E.shape != (3, 2) or not np.all(np.isfinite(ctt)) \
            or not np.any(ctt) or not np.all(np.isfinite(E)):
        return None
    vals, vecs = np.linalg.eigh(0.5 * (ctt + ctt.T))
    if vals[-1] <= 0.0:
        return None
    T = np.asarray(motion.T, dtype=np.float64)
    T = T / np.linalg.norm(T)
    if np.max(np.abs(E.T @ E - np.eye(2))) > 1e-6 or np.max(np.abs(E.T @ T)) > 1e-6:
        raise ValueError("motion.tangent is not an orthonormal basis of the plane "
                         "perpendicular to motion.T, so motion.cov cannot be drawn")
    q = _chi2_2(level)
    a = np.linspace(0.0, 2.0 * math.pi, n)
    d = math.sqrt(q) * (vecs @ (np.sqrt(np.clip(vals, 0.0, None))[:, None]
                                * np.stack([np.cos(a), np.sin(a)])))   # (2, n)
    r = np.hypot(d[0], d[1])
    off = E @ d                                                           # (3, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        sinc = np.where(r > 0, np.sin(r) / np.where(r > 0, r, 1.0), 1.0)
    dirs = np.cos(r)[None, :] * T[:, None] + sinc[None, :] * off
    side = math.copysign(1.0, T[2]) if T[2] != 0 else 0.0
    if side == 0.0 or np.any(r >= math.pi / 2) or np.any(side * dirs[2] <= 1e-9):
        return np.empty((0, 2))
    cols = camera.cx + camera.fx * dirs[0] / dirs[2]
    rows = camera.cy + camera.fy * dirs[1] / dirs[2]
    return np.stack([cols, rows], axis=1)


def depth_range(depth, use=None, percentiles=(2.0, 98.0)):
    """(low, high) colour range of a depth map: the ``percentiles`` of its
    finite positive values on the pixels ``use`` (e.g. the robust fit's
    inliers), so that rejected pixels, undefined and negative depths (flow
    against the focus of expansion) and the few huge depths next to the FOE
    (where |A T| -> 0) do not set it.  (0, 1) when no such value exists."""
    depth = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(depth) & (depth > 0)
    if use is not None:
        ok &= np.asarray(use, dtype=bool)
    values = depth[ok]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(values, percentiles))
    if not hi > lo:
        hi = lo * 1.01 + 1e-12
    return lo, hi


# The colours of the pixels that carry no estimate, the same in every panel.
_MASKED = dict(facecolor="0.80", edgecolor="0.35", hatch="////")
_INVALID = "black"                      # Middlebury's colour of unknown flow
_REJECTED = "#d62728"                   # weight < 0.5 in the robust fit
_NODEPTH = "white"                      # depth undefined or negative


class _Display:
    """What a panel shows of an H x W image: every k-th pixel, k chosen so
    that about 1.5 image pixels fall on a pixel of the picture (a 1080p field
    in a 4.4-inch panel at 100 dpi: k = 3), so that drawing does not resample
    millions of pixels per layer.  Values are sampled at each k x k block's
    centre; the pixel classes (masked, invalid, rejected) are kept if any
    pixel of the block has them, so that no marked pixel disappears.  The
    axes stay in the full image's pixel coordinates."""

    def __init__(self, width, height, dpi, panel_inches=4.4):
        self.width, self.height = width, height
        self.k = k = max(1, math.ceil(max(width, height) / (1.5 * panel_inches * dpi)))
        self.rows = np.minimum(np.arange(math.ceil(height / k)) * k + k // 2, height - 1)
        self.cols = np.minimum(np.arange(math.ceil(width / k)) * k + k // 2, width - 1)
        self.extent = (-0.5, k * len(self.cols) - 0.5, k * len(self.rows) - 0.5, -0.5)

    def sample(self, image):
        image = np.asanyarray(image)  # keeps a masked array's mask
        return image if self.k == 1 else image[np.ix_(self.rows, self.cols)]

    def any(self, where):
        if self.k == 1:
            return where
        k, h, w = self.k, len(self.rows), len(self.cols)
        padded = np.zeros((h * k, w * k), bool)
        padded[:self.height, :self.width] = where
        return padded.reshape(h, k, w, k).any(axis=(1, 3))

    def show(self, ax, image, **kw):
        """Draw a full-size image (sampled here)."""
        return self.put(ax, self.sample(image), **kw)

    def put(self, ax, shown, **kw):
        """Draw an image already sampled (of shape (len(rows), len(cols)))."""
        return ax.imshow(shown, extent=self.extent, interpolation="nearest", **kw)


def _layer(ax, disp, where, colour):
    """Paint the pixels ``where`` in one solid colour (others transparent)."""
    import matplotlib.colors as mcolors

    if not np.any(where):
        return
    where = disp.any(where)
    rgba = np.zeros(where.shape + (4,), np.uint8)  # 8 MB for 1080p, not 66
    rgba[where] = np.round(np.array(mcolors.to_rgba(colour)) * 255).astype(np.uint8)
    ax.imshow(rgba, extent=disp.extent, interpolation="nearest", zorder=2)


def _hatch(ax, disp, where):
    """The masked-out pixels: light grey, hatched."""
    if not np.any(where):
        return
    _layer(ax, disp, where, _MASKED["facecolor"])
    shown = disp.any(where)
    x = disp.k * np.arange(shown.shape[1]) + (disp.k - 1) / 2.0
    y = disp.k * np.arange(shown.shape[0]) + (disp.k - 1) / 2.0
    cs = ax.contourf(x, y, shown.astype(np.float64), levels=[0.5, 1.5], colors="none",
                     hatches=[_MASKED["hatch"]], zorder=3)
    cs.set_edgecolor(_MASKED["edgecolor"])
    cs.set_linewidth(0.0)


def _mark_foe(ax, foe, width, height, region):
    """Mark the focus of expansion (a circled cross), its confidence region
    (a white-on-black curve) or, outside the image, an arrow at the border
    pointing to it.  Returns the words for the panel's title."""
    if region is not None and len(region):
        ax.plot(region[:, 0], region[:, 1], color="black", lw=2.6, zorder=5)
        ax.plot(region[:, 0], region[:, 1], color="white", lw=1.2, zorder=6)
    if foe is None:
        return "FOE at infinity (T parallel to the image plane)"
    x, y = foe
    if -0.5 <= x <= width - 0.5 and -0.5 <= y <= height - 0.5:
        if region is None or not len(region):  # a circled cross
            ax.plot([x], [y], marker="o", markersize=11, markerfacecolor="none",
                    markeredgecolor="black", markeredgewidth=2.5, zorder=7)
        # with its region: a cross only, under the region's curve, which may be small
        ax.plot([x], [y], marker="+", markersize=15, color="black", markeredgewidth=3.0,
                zorder=4.5)
        ax.plot([x], [y], marker="+", markersize=14, color="white", markeredgewidth=1.3,
                zorder=4.6)
        return f"FOE ({x:.1f}, {y:.1f}) px"
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    dx, dy = x - cx, y - cy
    s = min((width / 2.0 - 2) / abs(dx) if dx else math.inf,
            (height / 2.0 - 2) / abs(dy) if dy else math.inf)
    ex, ey = cx + s * dx, cy + s * dy
    start = (cx + 0.55 * s * dx, cy + 0.55 * s * dy)
    ax.annotate("", xy=(ex, ey), xytext=start, zorder=7,
                arrowprops=dict(arrowstyle="-|>,head_length=0.8,head_width=0.5", color="black",
                                lw=4.0))
    ax.annotate("", xy=(ex, ey), xytext=start, zorder=8,
                arrowprops=dict(arrowstyle="-|>,head_length=0.6,head_width=0.35",
                                color="white", lw=1.8))
    return f"FOE ({x:.0f}, {y:.0f}) px, outside: the white arrow points to it"


def _nice(value):
    """A round number (1, 2 or 5 times a power of ten) near ``value`` > 0."""
    e = math.floor(math.log10(value))
    m = value / 10 ** e
    return (1 if m < 1.5 else 2 if m < 3.5 else 5 if m < 7.5 else 10) * 10 ** e


def _arrows(ax, flow, motion, camera, use, rejected, step, on_frame):
    """Derotated flow (:func:`derotated_flow`, evaluated at the arrows only)
    as arrows at the centres of ``step`` x ``step`` cells; the robust fit's
    rejected pixels in red.  Returns the words for the title (the arrow
    scale)."""
    height, width = flow.shape[:2]
    rows = np.arange(step // 2, height, step)
    cols = np.arange(step // 2, width, step)
    R, C = np.meshgrid(rows, cols, indexing="ij")
    field = flow[R, C].astype(np.float64) - _rotational_at(motion.omega, camera, C, R)
    u, v = field[..., 0], field[..., 1]
    ok = use[R, C] & np.isfinite(u) & np.isfinite(v)
    bad = ok & rejected[R, C]
    good = ok & ~bad
    lengths = np.hypot(u[good], v[good])
    raw = flow[R, C].astype(np.float64)
    total = np.hypot(raw[..., 0], raw[..., 1])[good]
    total = float(np.percentile(total, 90)) if total.size else 0.0
    if not lengths.size or not np.any(lengths > 0):
        return "no derotated flow to draw"
    ref = float(np.percentile(lengths[lengths > 0], 90))
    note = ""
    if ref < 0.01 * total:  # the rotation explains the flow: do not blow up the residue
        ref, note = total, ", on the flow's scale (the rotation explains it)"
    gain = 0.9 * step / ref              # displayed px per px/frame of flow
    colour = "#ffd400" if on_frame else "black"
    kw = dict(angles="xy", scale_units="xy", scale=1.0 / gain, width=0.0035,
              headwidth=3.5, headlength=4.0, headaxislength=3.5, zorder=4)
    q = ax.quiver(C[good], R[good], u[good], v[good], color=colour,
                  edgecolor="black" if on_frame else "none",
                  linewidth=0.4 if on_frame else 0.0, **kw)
    if np.any(bad):
        ax.quiver(C[bad], R[bad], u[bad], v[bad], color=_REJECTED, **kw)
    key = _nice(ref)
    from matplotlib.patches import FancyBboxPatch

    ax.add_patch(FancyBboxPatch((0.015, 0.015), 0.27, 0.065, boxstyle="round,pad=0.005",
                                transform=ax.transAxes, facecolor="white", alpha=0.85,
                                edgecolor="0.5", lw=0.5, zorder=9))
    k = ax.quiverkey(q, 0.04, 0.048, key, f"{key:g} px/frame", labelpos="E",
                     coordinates="axes", color=colour, labelcolor="black",
                     fontproperties={"size": 7})
    k.set_zorder(10)
    return f"arrows x{gain:.3g}{note}"


def _frame_rgb(frame, shape, disp):
    """The frame's pixels shown, uint8 RGB, contrast from its 0.5-99.5%."""
    frame = np.asarray(frame)
    if frame.shape[:2] != tuple(shape) or frame.ndim not in (2, 3) or \
            (frame.ndim == 3 and frame.shape[2] not in (3, 4)):
        raise ValueError(f"frame must be an image of the flow's size {shape[1]}x{shape[0]} "
                         f"((H, W) grey or (H, W, 3) colour), got shape {frame.shape}")
    frame = disp.sample(frame)
    f = frame.astype(np.float64)[..., :3] if frame.ndim == 3 else frame.astype(np.float64)
    finite = f[np.isfinite(f)]
    lo, hi = (np.percentile(finite, [0.5, 99.5]) if finite.size else (0.0, 1.0))
    if not hi > lo:
        hi = lo + 1.0
    f = np.clip((f - lo) / (hi - lo), 0.0, 1.0)
    f[~np.isfinite(f)] = 0.0
    f = np.round(f * 255.0).astype(np.uint8)
    return np.repeat(f[..., None], 3, axis=2) if f.ndim == 2 else f


def _motion_text(motion, camera, robust):
    T, w = motion.T, motion.omega
    name = motion.method + (f" + robust {robust}" if robust else
                            " (robust)" if motion.weights is not None else "")
    model = getattr(motion, "model", None)
    head = f"{name}, {model} model" if model else name
    parts = []
    if motion.has_translation:
        sigma = getattr(motion, "T_sigma_deg", 0.0) or 0.0
        parts.append(f"T = ({T[0]:.4f}, {T[1]:.4f}, {T[2]:.4f})"
                     + (f" ± {sigma:.2g}°" if sigma > 0 else ""))
    if motion.has_rotation:
        parts.append(f"Ω = ({w[0]:.2e}, {w[1]:.2e}, {w[2]:.2e}) rad/frame")
    parts.append(f"{motion.n_valid} px used")
    line2 = (f"camera fx {camera.fx:.6g}, fy {camera.fy:.6g}, cx {camera.cx:.6g}, "
             f"cy {camera.cy:.6g} px")
    warn = []
    if getattr(motion, "weak_translation", False):
        warn.append("weak translation: T is not determined by this flow")
    if getattr(motion, "ambiguous", False):
        warn.append("ambiguous: another solution fits about as well")
    if getattr(motion, "sign_uncertain", False):
        warn.append("the sign of T is uncertain")
    text = f"{head}: " + ", ".join(parts) + "\n" + line2
    if warn:
        text += "\nwarning: " + "; ".join(warn)
    return text


def motion_figure(flow, motion, camera, depth=None, weights=None, frame=None, mask=None,
                  title=None, max_flow=None, robust=None, step=None, level=0.95, dpi=100):
    """A matplotlib Figure (Agg canvas, no pyplot state) summarising one
    estimate, for :func:`plot_motion` or a notebook:

    * the derotated flow ``flow - B Omega`` (:func:`derotated_flow`) as
      arrows on a grid (every ``step`` px, default about 24 arrows across),
      drawn on ``frame`` (the first frame of the pair, grey or colour) when
      given, else on the flow's colour coding; translational flow radiates
      from the focus of expansion, which is marked with its ``level``
      confidence region when ``motion.cov`` holds a covariance of T
      (:func:`foe_region`); arrows of pixels the robust fit rejected are red;
    * the flow in the Middlebury colour coding with its wheel (a panel of its
      own when the arrows are on the frame);
    * the relative depth ``depth`` ([EB] eq. 15), coloured over the robust
      range :func:`depth_range` of the inliers' depths (the colour bar's
      arrows: values beyond it are clipped), rejected pixels red, undefined
      or negative depth white;
    * the robust weights (``weights``, default ``motion.weights``).

    In every panel masked-out pixels (``mask`` False) are hatched grey and
    invalid flow (NaN, Inf, |value| > 1e9) black; a legend below says so.
    The title holds the method, model, T (with its rms error when known),
    Omega, the camera and the estimate's warnings (weak translation,
    ambiguous).

    A camera with distortion: ``flow``, ``frame`` and ``mask`` are of the
    distorted image and are resampled onto the pinhole grid of the same K
    (flowmotion.distortion), where ``depth``, ``weights`` and the focus of
    expansion of the library's results are; the picture is of that
    undistorted image."""
    _require("matplotlib", "matplotlib", "flowmotion plot")
    if camera.dist:
        from .distortion import undistortion
        f = np.asarray(flow)
        if f.ndim != 3 or f.shape[2] != 2:
            raise ValueError(f"flow must have shape (H, W, 2), got {f.shape}")
        und = undistortion(camera, f.shape[1], f.shape[0])
        flow = und.flow(f, mask)
        if frame is not None and np.ndim(frame) == 2:
            frame = und.image(frame, fill=np.nan)
        elif frame is not None:
            frame = np.stack([und.image(np.asarray(frame)[..., c], fill=np.nan)
                              for c in range(np.shape(frame)[2])], axis=-1)
        mask = None if mask is None else und.mask(mask)
        camera = camera.pinhole
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.ticker import FuncFormatter
    import matplotlib

    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (H, W, 2), got {flow.shape}")
    height, width = flow.shape[:2]
    shape = (height, width)
    valid = flow_valid(flow)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != shape:
            raise ValueError(f"mask must have the flow's shape {shape}, got {mask.shape}")
        mask = mask.astype(bool)
    masked = ~mask if mask is not None else np.zeros(shape, bool)
    invalid = ~valid & ~masked
    use = valid & ~masked
    if weights is None:
        weights = getattr(motion, "weights", None)
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != shape:
            raise ValueError(f"weights must have the flow's shape {shape}, got {weights.shape}")
        rejected = use & ~(weights >= 0.5)
    else:
        rejected = np.zeros(shape, bool)
    if depth is not None:
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != shape:
            raise ValueError(f"depth must have the flow's shape {shape}, got {depth.shape}")
    if max_flow is not None and not (max_flow > 0 and math.isfinite(max_flow)):
        raise ValueError(f"max_flow must be a positive number, got {max_flow!r}")
    _chi2_2(level)  # level in (0, 1)
    if not (isinstance(dpi, (int, float, np.integer, np.floating)) and 10 <= dpi <= 1200):
        raise ValueError(f"dpi must be a number from 10 to 1200, got {dpi!r}")
    disp = _Display(width, height, dpi)
    rgb_frame = _frame_rgb(frame, shape, disp) if frame is not None else None
    if step is None:
        step = max(4, int(round(max(width, height) / 24.0)))
    elif not (isinstance(step, (int, np.integer)) and step >= 1):
        raise ValueError(f"step must be a positive whole number of pixels, got {step!r}")

    foe = focus_of_expansion(motion.T, camera) if motion.has_translation else None
    region = foe_region(motion, camera, level) if motion.has_translation else None
    mags = np.hypot(flow[..., 0][valid], flow[..., 1][valid])
    top = max_flow if max_flow else (float(mags.max()) if mags.size else 0.0)
    # the colours of the pixels shown only, scaled by the whole field's largest flow
    colours = flow_to_color(disp.sample(flow), top if top > 0 else None)

    panels = ["arrows"] + (["colour"] if rgb_frame is not None else [])
    if depth is not None:
        panels.append("depth")
    if weights is not None:
        panels.append("weights")
    ncols = 2 if len(panels) == 4 else len(panels)
    nrows = 2 if len(panels) == 4 else 1
    aspect = height / width
    fig = Figure(figsize=(max(4.4 * ncols, 7.0), (3.3 * aspect + 0.75) * nrows + 1.3),
                 dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    region_text = None
    if motion.has_translation and region is not None:
        region_text = (f"{100 * level:g}% region of the FOE" if len(region) else
                       f"the {100 * level:g}% region of T reaches T_z = 0: FOE unbounded")
    legend = []
    for ax, kind in zip(axes, panels):
        ax.tick_params(labelsize=7)
        if kind == "arrows":
            disp.put(ax, rgb_frame if rgb_frame is not None else colours, zorder=1)
            what = ("derotated flow u − BΩ" if motion.has_rotation else
                    "flow (the method assumes no rotation)")
            what += (" on the frame" if rgb_frame is not None
                     else f" on the flow colours (max {top:.2g} px)")
            scale = _arrows(ax, flow, motion, camera, use, rejected, step,
                            rgb_frame is not None)
            label = f"{what}, {scale}"
        elif kind == "colour":
            disp.put(ax, colours, zorder=1)
            label = f"flow, Middlebury colours (max {top:.2g} px/frame)"
        elif kind == "depth":
            lo, hi = depth_range(depth, use & ~rejected)
            cmap = matplotlib.colormaps["viridis_r"]
            shown = np.where(use & ~rejected & np.isfinite(depth) & (depth > 0), depth, np.nan)
            # depth is known up to the scale |T|: a logarithmic scale shows ratios evenly
            norm = (LogNorm(vmin=lo, vmax=hi) if hi > 2 * lo
                    else Normalize(vmin=lo, vmax=hi))
            im = disp.show(ax, np.ma.masked_invalid(shown), cmap=cmap, norm=norm, zorder=1)
            ax.set_facecolor(_NODEPTH)
            _layer(ax, disp, use & ~rejected & ~(np.isfinite(depth) & (depth > 0)), _NODEPTH)
            _layer(ax, disp, rejected, _REJECTED)
            cb = fig.colorbar(im, ax=ax, shrink=0.85, extend="both", pad=0.02)
            cb.set_label("Z, units of |T| (2-98% of the inliers)", fontsize=7)
            cb.ax.tick_params(which="both", labelsize=7)
            plain = FuncFormatter(lambda v, _: f"{v:.3g}")
            cb.ax.yaxis.set_major_formatter(plain)
            cb.ax.yaxis.set_minor_formatter(
                FuncFormatter(lambda v, _: f"{v:.3g}" if f"{v:.3g}"[0] in "1235" else ""))
            label = "relative depth Z ([EB] eq. 15), near = yellow"
        else:
            im = disp.show(ax, weights, cmap="gray", vmin=0.0, vmax=1.0, zorder=1)
            cb = fig.colorbar(im, ax=ax, shrink=0.85, pad=0.02)
            cb.set_label("weight (< 0.5: rejected)", fontsize=7)
            cb.ax.tick_params(labelsize=7)
            label = "robust weights" + (f" ({robust})" if robust else "")
        _layer(ax, disp, invalid, _INVALID)
        _hatch(ax, disp, masked)
        foe_text = (_mark_foe(ax, foe, width, height, region) if motion.has_translation
                    else None)
        if kind != "arrows" and foe_text and "outside" not in foe_text:
            foe_text = None  # said once, in the first panel
        if kind == "colour":
            inset = ax.inset_axes([0.80, 0.0, 0.20, 0.20])  # imshow keeps the wheel round
            inset.imshow(color_wheel_image(), interpolation="bilinear")
            inset.axis("off")
        ax.set_xlim(-0.5, width - 0.5)
        ax.set_ylim(height - 0.5, -0.5)
        ax.set_title(textwrap.fill(label, 64) + (f"\n{foe_text}" if foe_text else ""),
                     fontsize=8)
    axes[0].set_xlabel("column (px)", fontsize=7)
    axes[0].set_ylabel("row (px)", fontsize=7)
    if rgb_frame is None:
        inset = axes[0].inset_axes([0.82, 0.0, 0.18, 0.18])
        inset.imshow(color_wheel_image(), interpolation="bilinear")
        inset.axis("off")
    inside = foe is not None and (-0.5 <= foe[0] <= width - 0.5
                                  and -0.5 <= foe[1] <= height - 0.5)
    if region_text and len(region) and not np.any(
            (region[:, 0] >= -0.5) & (region[:, 0] <= width - 0.5)
            & (region[:, 1] >= -0.5) & (region[:, 1] <= height - 0.5)):
        region_text += " (outside the image)"
    if motion.has_translation and not inside:
        legend.append(Line2D([], [], color="black", lw=1.5, marker=">", markersize=6,
                             label="towards the FOE, outside the image" if foe is not None
                             else "FOE at infinity"))
    elif motion.has_translation:
        if region is not None and len(region):
            legend.append(Line2D([], [], marker="+", markersize=9, color="black",
                                 markeredgewidth=1.5, linestyle="none",
                                 label="focus of expansion"))
        else:
            legend.append(Line2D([], [], marker="o", markersize=8, markerfacecolor="none",
                                 markeredgecolor="black", markeredgewidth=2, linestyle="none",
                                 label="focus of expansion"))
    if motion.has_translation and region_text:
        legend.append(Line2D([], [], color="black", lw=1.2, label=region_text))
    if np.any(rejected):
        legend.append(Patch(facecolor=_REJECTED, label="rejected by the robust fit "
                                                       "(weight < 0.5)"))
    if depth is not None and np.any(use & ~rejected & ~(np.isfinite(depth) & (depth > 0))):
        legend.append(Patch(facecolor=_NODEPTH, edgecolor="0.5",
                            label="depth undefined or negative"))
    if np.any(masked):
        legend.append(Patch(label="masked out", **_MASKED))
    if np.any(invalid):
        legend.append(Patch(facecolor=_INVALID, label="invalid flow (NaN / unknown)"))
    if legend:
        fig.legend(handles=legend, loc="outside lower center", ncol=min(len(legend), 3),
                   fontsize=7, frameon=False)
    text = (title + "\n" if title else "") + _motion_text(motion, camera, robust)
    chars = int(fig.get_figwidth() * 15)  # about 15 characters of 8.5 pt per inch
    fig.suptitle("\n".join(textwrap.fill(line, chars) for line in text.split("\n")),
                 fontsize=8.5)
    return fig


def plot_motion(path, flow, motion, camera, depth=None, weights=None, title=None,
                max_flow=None, dpi=100, *, frame=None, mask=None, robust=None, step=None,
                level=0.95):
    """Write :func:`motion_figure` to ``path``: PNG, or the format of its
    extension (``.jpg`` JPEG, ``.pdf``, ``.svg``, ...; see
    :func:`save_figure`).  ``path`` is a file name, written atomically
    (flowmotion.io.atomic_write: a failure leaves an old file as it was), or
    a binary file object.  Needs matplotlib."""
    fmt = figure_format(path) if not hasattr(path, "write") else None
    fig = motion_figure(flow, motion, camera, depth=depth, weights=weights, frame=frame,
                        mask=mask, title=title, max_flow=max_flow, robust=robust, step=step,
                        level=level, dpi=dpi)
    save_figure(fig, path, dpi=dpi, format=fmt)


def figure_format(path, format=None):
    """The file format :func:`save_figure` writes for ``path``: ``format``,
    else the name's extension in lower case (``x.JPG`` -> ``"jpg"``), else
    ``"png"``; a ``ValueError`` naming the formats when matplotlib's Agg
    canvas cannot write it (checked before any work, so that a long run does
    not end in a picture it cannot save).  Needs matplotlib."""
    _require("matplotlib", "matplotlib", "flowmotion.viz")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    name = os.fspath(path)
    if format is None:
        format = os.path.splitext(name)[1].lstrip(".").lower() or "png"
    supported = FigureCanvasAgg.get_supported_filetypes()
    if format not in supported:
        raise ValueError(f"{name}: cannot write a figure as {format!r}; expected one of "
                         f"{', '.join(sorted(supported))}")
    return format


def save_figure(fig, path, dpi=100, format=None):
    """Save a matplotlib figure atomically (:func:`flowmotion.io.atomic_write`:
    a failure leaves an old file as it was).  The format is that of
    :func:`figure_format`: ``format``, else the name's extension (``.png``,
    ``.jpg`` / ``.jpeg``, ``.pdf``, ``.svg``, ``.tif``, ``.webp``, ... as the
    figure's canvas supports them), else PNG; an unknown extension is a
    ``ValueError`` before anything is written.  JPEG is written at quality 92
    (matplotlib's default 75 smears the arrows and the hatching), on the
    figure's white background.  ``path`` may also be a binary file object
    (written directly, PNG unless ``format``)."""
    if hasattr(path, "write"):
        format = format or "png"
        fig.savefig(path, format=format, dpi=dpi, **_format_options(format))
        return
    format = figure_format(path, format)
    with atomic_write(path) as f:
        fig.savefig(f, format=format, dpi=dpi, **_format_options(format))


def _format_options(format):
    if format in ("jpg", "jpeg"):
        return {"pil_kwargs": {"quality": 92}}
    return {}
