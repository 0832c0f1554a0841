"""Camera trajectories from sequences: per pair T, Omega (and their
covariance), the relative scale of consecutive pairs from their depth maps,
and camera-to-world poses composed with one global scale unknown.

>>> traj = trajectory("frames/", camera)               # images: Horn-Schunck flow first
>>> traj = trajectory("clip.mp4", camera)              # a video (flowmotion.frames, PyAV)
>>> traj = trajectory(flows, camera, kind="flows")     # precomputed flow of each pair
>>> traj.write("poses.txt")                            # TUM; .csv, .json by the name

Geometry (x right, y down, z forward; [BH] eq. 1): a scene point moves
relative to the camera by ``dX/dt = -T - Omega x X``, i.e. the camera moves
with the body-frame velocity ``v = |v| T`` and angular velocity ``Omega``.
Held constant over one frame interval, this twist integrates to the pose
increment ``exp(xi)`` of SE(3): ``R = exp([Omega]x)``, ``p = V(Omega) v``
with ``V = I + (1 - cos t)/t^2 [Omega]x + (t - sin t)/t^3 [Omega]x^2``
(t = |Omega|); camera-to-world poses compose as ``g_k+1 = g_k exp(xi_k)``, so
``R_k+1 = R_k exp([Omega_k]x)``.  The relative motion of the points,
``X_k+1 = R^T X_k - R^T V v``, has ``R^T = exp(-[Omega]x)``: the OpenCV
two-view rotation of :meth:`flowmotion.Motion.to_opencv` (``Rodrigues(-Omega)``).
The world frame is the first camera's; quaternions are Hamilton's (x, y, z,
w) with w >= 0, as the TUM format and evo expect.

Scale ([EB] eq. 15): pair k's depth map d_k lives on frame k's pixels in
units of that pair's |v_k|.  A point at pixel x of frame k, depth
``Z_k = d_k(x) |v_k|``, is seen at ``x' = x + flow_k(x)`` in frame k+1 with
depth ``Z_k+1 = [R^T X_k]_z - [R^T V v_k]_z = |v_k| (d_k r_z - tau_z)``,
``r_z = [exp(-[Omega_k]x) (x, y, 1)]_z`` (the rotation's share: a point
beside the optical axis changes depth when the camera turns) and
``tau = exp(-[Omega_k]x) V(Omega_k) T_k`` (the camera advancing along its
axis: ``Z_k+1 = Z_k - T_z`` without rotation).  Pair k+1 measures the same
depth as ``d_k+1(x') |v_k+1|``, so each pixel gives
``|v_k+1| / |v_k| = (d_k(x) r_z - tau_z) / d_k+1(x')``.  The ratio is the
median of the log ratios over the pixels where both depths are well
conditioned: inliers of both fits (robust weights >= 0.5 where the estimate
has them, and a residual across A T below 3 robust standard deviations),
positive depths, and a translational flow (parallax) of at least
``min_parallax_px`` in both pairs (far from the focus of expansion and from
points at infinity, where eq. 15 divides by a vanishing flow).  d_k+1 is
interpolated at x' bilinearly in inverse depth (the flow is linear in it),
from four valid neighbours only.

Its uncertainty (of the log ratio) adds in quadrature (1) the spread of the
pixels: the median of each 32 x 32 tile, their robust standard deviation
over the square root of their number (tiles, not pixels, because
Horn-Schunck flow errors are correlated over tens of pixels; 32 px, or
min(W, H) / 8 down to 8 px on small images), and (2) the
uncertainty of both pairs' motions (``Motion.cov``, 5 x 5 over the tangent
coordinates of T and Omega) carried through by central differences of the
median along the principal axes of each covariance (one sigma each way).
Where an estimate has no covariance (zeros) term (2) is zero.

A pair without translation (model "rotation" or "none", or
``weak_translation``: the flow does not determine T) moves the camera by
its rotation only; the scale cannot be carried across it, so the next
translating pair keeps the last known scale with status ``"held"`` and an
infinite sigma: the poses after it are up to an unknown factor (said, not
hidden).  Likewise when too few pixels qualify for the ratio.
"""
from __future__ import annotations

import dataclasses
import glob
import io as _pyio
import json
import math
import numbers
import os
import warnings

import numpy as np

from . import io as fio
from ._core import METHODS, Camera, Motion, _plain, default_context

try:
    from ._core import _NOT_ROBUST  # methods without a robust mode
except ImportError:  # pragma: no cover - a core without the table
    _NOT_ROBUST = ()
from .errors import FlowmotionError, InvalidArgumentError

__all__ = ["trajectory", "Trajectory", "Step", "ScaleRatio", "scale_ratio", "pair_fields",
           "so3_exp", "se3_exp", "quaternion_from_matrix", "matrix_from_quaternion",
           "write_trajectory", "write_tum", "write_csv", "write_json", "plot_trajectory",
           "TrajectoryWarning", "SequenceError", "DEFAULT_METHOD", "FORMATS", "CSV_COLUMNS",
           "tum_text", "csv_text", "json_text", "trajectory_text", "csv_rows", "format_of"]

#: The estimator: "auto" where the library has it, else bh-ml2 with Tukey IRLS.
DEFAULT_METHOD = "auto" if "auto" in METHODS else "bh-ml2"
_DEFAULT = object()  # robust= not given: Tukey for the fixed methods, auto's own for auto

#: Output formats by name and the suffixes that select them.
FORMATS = {"tum": (".txt", ".tum"), "csv": (".csv",), "json": (".json",)}

_FLOW_ONLY = (".flo", ".npy", ".npz")  # suffixes that are flow files, never frames


class TrajectoryWarning(UserWarning):
    """A pose whose scale could not be measured (held from the previous pair)."""


# ---------------------------------------------------------------------------
# rotations and rigid motions
# ---------------------------------------------------------------------------
def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _vec3(name, value):
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return a


def so3_exp(omega) -> np.ndarray:
    """Rotation matrix exp([omega]x) (Rodrigues), float64 3 x 3; a series
    for angles below 1e-4 rad."""
    w = _vec3("omega", omega)
    t2 = float(w @ w)
    K = _skew(w)
    if t2 < 1e-8:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    return np.eye(3) + a * K + b * (K @ K)


def se3_exp(v, omega):
    """(R, p) = exp of the twist (v, omega) (body-frame velocity held for one
    unit of time): R = exp([omega]x), p = V v, V = I + (1 - cos t)/t^2 K +
    (t - sin t)/t^3 K^2, K = [omega]x, t = |omega| (series below 1e-4)."""
    v = _vec3("v", v)
    w = _vec3("omega", omega)
    t2 = float(w @ w)
    K = _skew(w)
    if t2 < 1e-8:
        b, c = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        t = math.sqrt(t2)
        b, c = (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)
    V = np.eye(3) + b * K + c * (K @ K)
    return so3_exp(w), V @ v


def quaternion_from_matrix(R) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, Hamilton
    convention (R v = q v q*), w >= 0; by the largest of the four
    diagonal combinations (Shepperd's method), so it is accurate for every
    angle. R must be orthonormal with det +1 (within 1e-6)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"R must be a finite 3 x 3 matrix, got shape {R.shape}")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError("R is not a rotation matrix (R R^T != I or det R < 0)")
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cands = (tr, R[0, 0], R[1, 1], R[2, 2])
    i = int(np.argmax(cands))
    if i == 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif i == 1:
        s = 2.0 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif i == 2:
        s = 2.0 * math.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 0.0))
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 0.0))
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def matrix_from_quaternion(q) -> np.ndarray:
    """The rotation matrix of a quaternion (x, y, z, w) (normalised first)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or not np.linalg.norm(q) > 0:
        raise ValueError(f"q must be 4 finite numbers (x, y, z, w), not all 0, got {q!r}")
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


# ---------------------------------------------------------------------------
# per-pair depth maps and the scale ratio
# ---------------------------------------------------------------------------
def _grid(camera, width, height):
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                             np.arange(height, dtype=np.float64))
    return (cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy


def _inverse_depth(u, v, x, y, T, omega):
    """Per pixel (all arrays of one shape, normalised units): inverse depth
    1/d = (A T).(u - B Omega) / |A T|^2 ([EB] eq. 15, in units of 1/|T|),
    the flow along A T (the parallax, |A T|/d) and the residual across it
    (the ML_2 residual of [BH] 3.2)."""
    a, b, c = omega
    ru = u - (a * x * y - b * (1.0 + x * x) + c * y)
    rv = v - (a * (1.0 + y * y) - b * x * y - c * x)
    ax = -T[0] + x * T[2]
    ay = -T[1] + y * T[2]
    n2 = ax * ax + ay * ay
    with np.errstate(divide="ignore", invalid="ignore"):
        n = np.sqrt(n2)
        dot = ax * ru + ay * rv
        return dot / n2, dot / n, (ax * rv - ay * ru) / n


@dataclasses.dataclass(frozen=True, eq=False)
class PairFields:
    """What the scale step needs of one pair (see :func:`pair_fields`):
    ``rho`` inverse depth (1/d, units 1/|T|), ``parallax_px`` and
    ``residual_px`` (flow along / across A T, pixels), ``inlier`` (bool),
    ``usable`` (inlier, rho > 0, parallax >= the threshold), the robust
    residual scale ``sigma_px``."""
    rho: np.ndarray
    parallax_px: np.ndarray
    residual_px: np.ndarray
    inlier: np.ndarray
    usable: np.ndarray
    sigma_px: float


_RESIDUAL_FLOOR_PX = 1e-3


def _pixel_scale(camera):
    return math.sqrt(camera.fx * camera.fy)


def pair_fields(flow, motion: Motion, camera: Camera, mask=None,
                min_parallax_px: float = 1.0) -> PairFields:
    """Depth-related maps of one pair from its flow (H, W, 2, pixels) and
    motion, in float64. Inliers: valid flow, inside ``mask`` (non-zero),
    robust weight >= 0.5 where ``motion.weights`` is given, and
    |residual| <= 3 x 1.4826 x median |residual| (a robust 3-sigma cut; at
    least 3e-3 px)."""
    flow = _flow_array(flow, "flow")
    h, w = flow.shape[:2]
    x, y = _grid(camera, w, h)
    valid = fio.flow_valid(flow)
    u = np.where(valid, flow[..., 0], np.nan).astype(np.float64) / camera.fx
    v = np.where(valid, flow[..., 1], np.nan).astype(np.float64) / camera.fy
    rho, par, res = _inverse_depth(u, v, x, y, np.asarray(motion.T, float),
                                   np.asarray(motion.omega, float))
    f = _pixel_scale(camera)
    par, res = par * f, res * f
    ok = valid & np.isfinite(rho) & np.isfinite(res)
    if mask is not None:
        ok &= np.asarray(mask) != 0
    if motion.weights is not None and np.shape(motion.weights) == (h, w):
        ok &= np.asarray(motion.weights) >= 0.5
    sigma = float(1.4826 * np.median(np.abs(res[ok]))) if ok.any() else math.nan
    # below 1e-3 px a residual is rounding, not an outlier (noise-free flow)
    inlier = ok & (np.abs(res) <= 3.0 * max(sigma, _RESIDUAL_FLOOR_PX))
    with np.errstate(invalid="ignore"):
        usable = inlier & (rho > 0) & (par >= float(min_parallax_px))
    return PairFields(rho, par, res, inlier, usable, sigma)


@dataclasses.dataclass(frozen=True)
class ScaleRatio:
    """|v_k+1| / |v_k| of two consecutive pairs: ``ratio`` (NaN when unknown),
    ``log_sigma`` the standard deviation of log(ratio) (``sigma_pixels`` and
    ``sigma_motion`` its two terms), ``n_pixels`` and ``n_tiles`` used,
    ``reason`` why it is unknown (empty otherwise)."""
    ratio: float
    log_sigma: float
    n_pixels: int
    n_tiles: int
    sigma_pixels: float
    sigma_motion: float
    reason: str = ""

    @property
    def known(self) -> bool:
        return math.isfinite(self.ratio)

    @property
    def sigma(self) -> float:
        """First-order standard deviation of the ratio itself."""
        return self.ratio * self.log_sigma


def _bilinear_setup(px, py, width, height):
    """Indices of the four neighbours of (px, py) and their weights; rows
    whose neighbours fall outside the image are marked False."""
    x0 = np.floor(px)
    y0 = np.floor(py)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 <= width - 2) & (y0 <= height - 2)
    x0 = np.where(inside, x0, 0).astype(np.intp)
    y0 = np.where(inside, y0, 0).astype(np.intp)
    fx, fy = px - x0, py - y0
    idx = np.stack([y0 * width + x0, y0 * width + x0 + 1, (y0 + 1) * width + x0,
                    (y0 + 1) * width + x0 + 1])
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    return inside, idx, wts


_TILE = 32


def _tile_size(width, height):
    """Tiles of the pixel-spread term: 32 px (about the correlation length
    of Horn-Schunck flow errors on Yosemite), smaller for small images
    (min(W, H) / 8, at least 8 px) so that there are enough of them."""
    return int(min(_TILE, max(8, min(width, height) // 8)))


_MIN_TILE_PIXELS = 16
_MIN_TILES = 4
_MIN_PIXELS = 200


def _robust_std(a):
    return 1.4826 * float(np.median(np.abs(a - np.median(a))))


def _principal_steps(motion):
    """(t1, t2, dOmega) steps of one sigma along the principal axes of the
    motion's 5 x 5 covariance (none if it has no covariance)."""
    cov = motion.cov
    tangent = motion.tangent
    if cov is None or tangent is None:
        return []
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (5, 5) or not np.all(np.isfinite(cov)) or not np.any(cov):
        return []
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    return [math.sqrt(val) * vecs[:, i] for i, val in enumerate(vals) if val > 0]


def _perturbed(motion, step):
    """T and Omega of ``motion`` moved by ``step`` = (t1, t2, dOmega): T
    along its tangent basis (renormalised), Omega added."""
    E = np.asarray(motion.tangent, dtype=np.float64).reshape(3, 2)
    T = np.asarray(motion.T, float) + E @ step[:2]
    return T / np.linalg.norm(T), np.asarray(motion.omega, float) + step[2:]


def scale_ratio(flow0, motion0: Motion, fields0: PairFields, fields1: PairFields,
                camera: Camera, flow1=None, motion1: "Motion | None" = None) -> ScaleRatio:
    """|v_k+1| / |v_k| from pair k (``flow0``, ``motion0``, its
    :func:`pair_fields`) and pair k+1 (its fields; ``flow1`` and ``motion1``
    add the uncertainty of pair k+1's motion). See the module's notes."""
    flow0 = _flow_array(flow0, "flow0")
    h, w = flow0.shape[:2]
    x, y = _grid(camera, w, h)
    rows, cols = np.nonzero(fields0.usable)
    with np.errstate(invalid="ignore"):
        px = cols + flow0[rows, cols, 0].astype(np.float64)
        py = rows + flow0[rows, cols, 1].astype(np.float64)
    inside, idx, wts = _bilinear_setup(px, py, w, h)
    ok = inside & fields1.usable.ravel()[idx].all(axis=0)
    rows, cols, idx, wts = rows[ok], cols[ok], idx[:, ok], wts[:, ok]
    xs, ys = x[rows, cols], y[rows, cols]
    u0 = flow0[rows, cols, 0].astype(np.float64) / camera.fx
    v0 = flow0[rows, cols, 1].astype(np.float64) / camera.fy
    nb, pos = np.unique(idx, return_inverse=True)  # the neighbours in frame k+1
    pos = pos.reshape(idx.shape)

    def log_ratios(T0, om0, rho0, rho1_nb):
        """log((d_k r_z - tau_z) / d_k+1(x')) per pixel, with
        d_k r_z - tau_z = (r_z - tau_z rho_k) / rho_k."""
        R, p = se3_exp(T0, om0)
        Rt = R.T  # exp(-[Omega]x): the points' rotation from frame k to k+1
        tau_z = float((Rt @ p)[2])
        rz = Rt[2, 0] * xs + Rt[2, 1] * ys + Rt[2, 2]
        rho1 = (wts * rho1_nb[pos]).sum(axis=0)  # bilinear in inverse depth
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.log(rz - tau_z * rho0) - np.log(rho0) + np.log(rho1)

    T0, om0 = np.asarray(motion0.T, float), np.asarray(motion0.omega, float)
    rho0 = fields0.rho[rows, cols]
    rho1_nb = fields1.rho.ravel()[nb]
    L = log_ratios(T0, om0, rho0, rho1_nb)
    good = np.isfinite(L)
    n = int(good.sum())
    tile = _tile_size(w, h)
    tiles = (rows // tile) * (w // tile + 1) + cols // tile
    tile_ids, counts = np.unique(tiles[good], return_counts=True)
    big = tile_ids[counts >= _MIN_TILE_PIXELS]
    if n < _MIN_PIXELS or big.size < _MIN_TILES:
        return ScaleRatio(math.nan, math.inf, n, int(big.size), math.inf, math.inf,
                          f"{n} pixels in {big.size} tiles qualify (need {_MIN_PIXELS} in at "
                          f"least {_MIN_TILES} tiles of {tile} x {tile} with "
                          f"{_MIN_TILE_PIXELS} each)")
    med = float(np.median(L[good]))
    # (1) the pixels: medians of tiles, their robust spread / sqrt(number);
    # sqrt(pi / 2): the efficiency of a median against a mean
    tile_meds = np.array([np.median(L[good & (tiles == t)]) for t in big])
    sigma_pix = math.sqrt(math.pi / 2) * _robust_std(tile_meds) / math.sqrt(big.size)
    # (2) the motions: the median of the same pixels at +-1 sigma along each
    # principal axis of each pair's covariance (central differences)
    var_motion = 0.0
    for step in _principal_steps(motion0):
        meds = []
        for sgn in (1.0, -1.0):
            Tp, omp = _perturbed(motion0, sgn * step)
            rho0p = _inverse_depth(u0, v0, xs, ys, Tp, omp)[0]
            meds.append(np.nanmedian(log_ratios(Tp, omp, rho0p, rho1_nb)[good]))
        var_motion += (0.5 * (meds[0] - meds[1])) ** 2
    if motion1 is not None and flow1 is not None:
        flow1 = _flow_array(flow1, "flow1")
        r1, c1 = np.divmod(nb, w)
        u1 = flow1[r1, c1, 0].astype(np.float64) / camera.fx
        v1 = flow1[r1, c1, 1].astype(np.float64) / camera.fy
        for step in _principal_steps(motion1):
            meds = []
            for sgn in (1.0, -1.0):
                Tp, omp = _perturbed(motion1, sgn * step)
                rho1p = _inverse_depth(u1, v1, x[r1, c1], y[r1, c1], Tp, omp)[0]
                meds.append(np.nanmedian(log_ratios(T0, om0, rho0, rho1p)[good]))
            var_motion += (0.5 * (meds[0] - meds[1])) ** 2
    sigma_mot = math.sqrt(var_motion)
    return ScaleRatio(math.exp(med), math.hypot(sigma_pix, sigma_mot), n, int(big.size),
                      sigma_pix, sigma_mot)


# ---------------------------------------------------------------------------
# the trajectory
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Step:
    """Pair k (frames k -> k+1): its ``motion`` (robust weights dropped,
    ``inliers`` counts them), the ``ratio`` |v_k| / |v_k-1| measured from
    the depth maps (a :class:`ScaleRatio`, None for the first translating
    pair), ``scale`` = |v_k| in units of the first translating pair's |v|,
    ``log_scale_sigma`` its accumulated uncertainty (sqrt of the sum of the
    ratios' log variances; inf after a held scale), ``status``:
    ``"reference"`` (the first translating pair: scale 1 by definition),
    ``"measured"``, ``"held"`` (ratio unknown: the previous scale kept),
    ``"no-translation"`` (the camera only rotated: no translation)."""
    index: int
    frame0: object
    frame1: object
    t0: float
    t1: float
    motion: Motion
    ratio: "ScaleRatio | None"
    scale: float
    log_scale_sigma: float
    status: str
    inliers: int = 0

    @property
    def translates(self) -> bool:
        return self.status != "no-translation"


def _omega_sigma(motion):
    cov = motion.cov
    if cov is None or np.shape(cov) != (5, 5):
        return [math.nan] * 3
    d = np.diag(np.asarray(cov, dtype=np.float64))[2:]
    return [math.sqrt(v) if v > 0 else (0.0 if v == 0 else math.nan) for v in d]


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """Camera-to-world poses of frames 0..N (world = the first camera's
    frame, translation in units of the first translating pair's |v|) and the
    N pairs between them. ``times`` in seconds (video pts, ``times=``,
    ``index / fps``) or frame indices; ``labels`` the frames' names
    (files) or indices."""
    times: np.ndarray
    labels: tuple
    positions: np.ndarray
    rotations: np.ndarray
    steps: tuple
    camera: Camera
    method: str
    robust: "str | None"
    time_unit: str = "s"

    @property
    def quaternions(self) -> np.ndarray:
        """(N+1, 4) Hamilton quaternions (x, y, z, w) of ``rotations``."""
        return np.array([quaternion_from_matrix(R) for R in self.rotations])

    @property
    def ratios(self) -> np.ndarray:
        """|v_k| / |v_k-1| per pair (NaN where not measured)."""
        return np.array([s.ratio.ratio if s.ratio is not None else math.nan
                         for s in self.steps])

    @property
    def ratio_sigmas(self) -> np.ndarray:
        return np.array([s.ratio.log_sigma if s.ratio is not None else math.nan
                         for s in self.steps])

    @property
    def scales(self) -> np.ndarray:
        return np.array([s.scale for s in self.steps])

    @property
    def path_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def to_dict(self) -> dict:
        """Plain JSON types (NaN and infinities as None): the poses with R as
        a quaternion (x, y, z, w) and the pairs with their motion."""
        poses = [{"frame": _plain(lab), "t": float(t), "position": _plain(p),
                  "quaternion": _plain(q)}
                 for lab, t, p, q in zip(self.labels, self.times, self.positions,
                                         self.quaternions)]
        pairs = []
        for s in self.steps:
            r = s.ratio
            pairs.append({
                "pair": s.index, "frame0": _plain(s.frame0), "frame1": _plain(s.frame1),
                "t0": _plain(s.t0), "t1": _plain(s.t1), "status": s.status,
                "scale": _plain(s.scale), "log_scale_sigma": _plain(s.log_scale_sigma),
                "ratio": None if r is None else _plain(r.ratio),
                "log_ratio_sigma": None if r is None else _plain(r.log_sigma),
                "ratio_detail": None if r is None else _plain(dataclasses.asdict(r)),
                "inliers": s.inliers,
                "omega_sigma": _plain(_omega_sigma(s.motion)),
                "motion": s.motion.to_dict(),
            })
        return {"format": "flowmotion-trajectory", "version": 1,
                "convention": "camera-to-world poses; world = the first camera's frame (x "
                              "right, y down, z forward); quaternion (x, y, z, w), Hamilton; "
                              "positions in units of the first translating pair's |T| (one "
                              "global scale unknown); omega in rad/frame",
                "time_unit": self.time_unit, "method": self.method, "robust": self.robust,
                "camera": {"fx": self.camera.fx, "fy": self.camera.fy, "cx": self.camera.cx,
                           "cy": self.camera.cy},
                "path_length": _plain(self.path_length), "poses": poses, "pairs": pairs}

    def write(self, path, format: "str | None" = None) -> None:
        """:func:`write_trajectory`."""
        write_trajectory(path, self, format)


def _compose(records, camera, times, labels, method, robust, time_unit):
    """Poses from the per-pair (motion, ratio, ...) records: the scale chain
    and g_k+1 = g_k exp(s_k T_k, Omega_k)."""
    R = np.eye(3)
    p = np.zeros(3)
    rotations, positions, steps = [R.copy()], [p.copy()], []
    scale, log_var, have_reference = math.nan, math.inf, False
    for rec in records:
        motion, ratio = rec["motion"], rec["ratio"]
        translates = rec["translates"]
        if not translates:
            status, s, lsig = "no-translation", 0.0, math.nan
        elif not have_reference:
            status, scale, log_var, have_reference = "reference", 1.0, 0.0, True
            s, lsig, ratio = scale, 0.0, None
        elif ratio is not None and ratio.known:
            scale *= ratio.ratio
            log_var += ratio.log_sigma ** 2
            status, s, lsig = "measured", scale, math.sqrt(log_var)
        else:
            log_var = math.inf
            status, s, lsig = "held", scale, math.inf
            warnings.warn(f"pair {rec['index']} ({rec['frame0']} -> {rec['frame1']}): the scale "
                          f"relative to the previous pair is unknown "
                          f"({ratio.reason if ratio is not None else 'the previous pair did not translate'}); "
                          f"the previous scale is kept, the poses from here on have an unknown "
                          f"scale factor", TrajectoryWarning, stacklevel=3)
        T = np.asarray(motion.T, float) if translates else np.zeros(3)
        dR, dp = se3_exp(s * T, np.asarray(motion.omega, float))
        p = p + R @ dp
        R = R @ dR
        # re-orthonormalise (rounding over long sequences)
        uu, _, vt = np.linalg.svd(R)
        R = uu @ vt
        rotations.append(R.copy())
        positions.append(p.copy())
        steps.append(Step(rec["index"], rec["frame0"], rec["frame1"], rec["t0"], rec["t1"],
                          motion, ratio, s, lsig, status, rec["inliers"]))
    return Trajectory(np.asarray(times, dtype=np.float64), tuple(labels), np.array(positions),
                      np.array(rotations), tuple(steps), camera, method, robust, time_unit)


# ---------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------
def _flow_array(flow, name):
    a = np.asarray(flow)
    if a.ndim != 3 or a.shape[2] != 2:
        raise ValueError(f"{name} must have shape (height, width, 2), got {a.shape}")
    if a.dtype.kind != "f":
        raise TypeError(f"{name} must be a floating-point array, got dtype {a.dtype}")
    return a


def _has_magic(text):
    return any(c in text for c in "*?[")


def _natural(names):
    from .frames import natural_key
    return sorted(names, key=natural_key)


def _kind_of_names(names, kind):
    """'frames' or 'flows' for a list of file names (by suffix)."""
    from .frames import IMAGE_SUFFIXES

    if kind in ("frames", "flows"):
        return kind
    lower = [os.fspath(n).lower() for n in names]
    flows = [n.endswith(_FLOW_ONLY) for n in lower]
    if all(flows):
        return "flows"
    if not any(flows):
        bad = [n for n, low in zip(names, lower) if not low.endswith(IMAGE_SUFFIXES)]
        if bad:
            raise ValueError(f"cannot tell whether {os.fspath(bad[0])!r} is a frame or a flow "
                             f"file by its name; give kind='frames' or kind='flows'")
        return "frames"
    raise ValueError("the inputs mix flow files (.flo, .npy, .npz) and images; give one kind")


def _resolve(source, kind):
    """(kind, items, video path or None): items a list of names or arrays,
    or an iterator; kind 'frames', 'flows' or 'video'."""
    from . import frames as fr

    if kind not in ("auto", "frames", "flows", "video"):
        raise ValueError(f"kind must be 'auto', 'frames', 'flows' or 'video', got {kind!r}")
    if isinstance(source, (str, os.PathLike)):
        text = os.fspath(source)
        if os.path.isdir(text):
            images = fr.image_files(text)
            flow_suffixes = _FLOW_ONLY + ((".png",) if kind == "flows" else ())
            flows = _natural([os.path.join(text, n) for n in os.listdir(text)
                              if not n.startswith(".") and n.lower().endswith(flow_suffixes)
                              and os.path.isfile(os.path.join(text, n))])
            if kind == "flows" or (kind == "auto" and flows and not images):
                if not flows:
                    raise ValueError(f"the folder {text!r} holds no flow files "
                                     f"({', '.join(fio.FLOW_SUFFIXES)})")
                return "flows", flows, None
            if kind == "auto" and flows and images:
                raise ValueError(f"the folder {text!r} holds both images and flow files; give "
                                 f"kind='frames' or kind='flows'")
            if not images:
                raise ValueError(f"the folder {text!r} holds no images "
                                 f"({', '.join(fr.IMAGE_SUFFIXES)})")
            return "frames", images, None
        if not os.path.lexists(text) and _has_magic(text):
            found = _natural([n for n in glob.glob(text) if not os.path.isdir(n)])
            if not found:
                raise FileNotFoundError(f"no file matches the pattern {text!r}")
            return _kind_of_names(found, kind), found, None
        if kind == "video" or (kind == "auto" and fr.is_video(text)):
            return "video", None, text
        return _kind_of_names([text], kind), [text], None
    if isinstance(source, np.ndarray):
        if kind == "video":
            raise ValueError("kind='video' needs a file name")
        if source.ndim == 4 and source.shape[3] == 2 and kind in ("auto", "flows"):
            return "flows", list(source), None
        if source.ndim == 3 and kind in ("auto", "frames"):
            return "frames", list(source), None
        raise ValueError(f"an array source must be (N, H, W) grey frames or (N, H, W, 2) "
                         f"flows, got shape {source.shape} for kind {kind!r}")
    if isinstance(source, (list, tuple)):
        if not source:
            raise ValueError("the sequence is empty")
        if all(isinstance(s, (str, os.PathLike)) for s in source):
            if kind == "video":
                raise ValueError("kind='video' takes one video file")
            return _kind_of_names(source, kind), [os.fspath(s) for s in source], None
        first = np.asarray(source[0])
        if kind == "auto":
            kind = "flows" if first.ndim == 3 and first.shape[2] == 2 else "frames"
        return kind, list(source), None
    if hasattr(source, "__iter__") or hasattr(source, "__next__"):
        if kind not in ("frames", "flows"):
            raise ValueError("an iterator source needs kind='frames' or kind='flows'")
        return kind, iter(source), None
    raise TypeError(f"source must be a folder, a pattern, a video or flow file, a list of "
                    f"files or arrays, or an array; got {type(source).__name__}")


def _check_times(times, fps):
    if times is not None and fps is not None:
        raise ValueError("give times= or fps=, not both")
    if fps is not None:
        if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or \
                not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        fps = float(fps)
    if times is not None:
        times = np.asarray(times, dtype=np.float64)
        if times.ndim != 1 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
            raise ValueError("times must be finite, one per frame, strictly increasing")
    return times, fps


def _frame_stream(kind, items, video):
    """(label, time or None, image) per frame."""
    from .frames import video_frames

    if kind == "video":
        for fr_ in video_frames(video):
            yield fr_.index, fr_.time, fr_.image
        return
    for i, item in enumerate(items):
        if isinstance(item, (str, os.PathLike)):
            yield os.fspath(item), None, fio.read_gray(item)
        else:
            image = np.asarray(item)
            if image.ndim != 2:
                raise ValueError(f"frame {i} must be a 2-D grey image, got shape {image.shape}"
                                 + (" (convert colour to grey first: flowmotion.io.read_gray "
                                    "does it for files)" if image.ndim == 3 else ""))
            yield i, None, image


def _pair_stream(kind, items, video, flow_options, context):
    """Per pair: (flow, (label0, time0), (label1, time1))."""
    if kind == "flows":
        for i, item in enumerate(items):
            if isinstance(item, (str, os.PathLike)):
                flow = fio.read_flow(item)
                yield flow, (i, None), (i + 1, None), os.fspath(item)
            else:
                yield _flow_array(item, f"flow {i}"), (i, None), (i + 1, None), None
        return
    from .flow import FlowPlan

    plan = None
    prev = None
    try:
        for label, t, image in _frame_stream(kind, items, video):
            if prev is not None:
                if image.shape != prev[2].shape:
                    raise ValueError(f"frame {label!r} is {image.shape[1]}x{image.shape[0]}, "
                                     f"the first frame {prev[2].shape[1]}x{prev[2].shape[0]}")
                if plan is None:
                    plan = FlowPlan(context, image.shape[1], image.shape[0],
                                    **(flow_options or {}))
                flow = plan.run(prev[2], image)
                yield flow, (prev[0], prev[1]), (label, t), None
            prev = (label, t, image)
    finally:
        if plan is not None:
            plan.close()


class SequenceError(FlowmotionError):
    """A pair of the sequence failed: ``.index`` (the pair), ``.cause``."""


def trajectory(source, camera: Camera, *, kind: str = "auto", method: "str | None" = None,
               robust=_DEFAULT, mask=None, fps=None, times=None, flow_options=None,
               context=None, min_parallax_px: float = 1.0, progress=False,
               **plan_options) -> Trajectory:
    """Camera poses of a sequence.

    ``source``: frames (a folder of images, a glob pattern, a list of image
    files or of 2-D grey arrays, an (N, H, W) array; flow by
    :func:`flowmotion.flow.horn_schunck` on each consecutive pair, options
    ``flow_options``), a video file (decoded by :mod:`flowmotion.frames`;
    timestamps from its pts), or precomputed flows (``kind="flows"``: flow
    files .flo / KITTI PNG / .npy / .npz, a folder of them, (H, W, 2)
    arrays or an (N, H, W, 2) array: flow k maps frame k to frame k+1).
    ``kind``: "auto" (by suffix, shape or content; KITTI PNG flows need
    kind="flows"), "frames", "flows" or "video"; an iterator needs it.

    ``method``: default "auto" where the library has it, else "bh-ml2";
    ``robust``: default "tukey" for the methods that have a robust mode
    (auto is robust by itself), None for plain least squares. ``mask``: (H, W) pixels to use
    in every pair. Times: the video's, else ``times=`` (one per frame),
    else ``index / fps``, else the frame index (``time_unit`` "frame").
    ``min_parallax_px``: the least flow along A T (pixels) for a pixel to
    enter the scale ratio. Memory: two flows and two frames at a time.

    Returns a :class:`Trajectory`. Errors: ``ValueError`` / ``TypeError``
    for bad arguments or inputs (naming them), file errors as
    :mod:`flowmotion.io` raises them, :class:`SequenceError` naming the
    pair when its estimate fails (with ``.cause``)."""
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
    method = DEFAULT_METHOD if method is None else method
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if robust is _DEFAULT:
        robust = None if method == "auto" or method in _NOT_ROBUST else "tukey"
    if method in ("bh-rotation",):
        raise ValueError("bh-rotation estimates no translation: a trajectory needs T")
    times, fps = _check_times(times, fps)
    if not (isinstance(min_parallax_px, numbers.Real) and math.isfinite(min_parallax_px)
            and min_parallax_px >= 0):
        raise ValueError(f"min_parallax_px must be a finite number >= 0, got {min_parallax_px!r}")
    if flow_options is not None and not isinstance(flow_options, dict):
        raise TypeError(f"flow_options must be a dict of horn_schunck options, got "
                        f"{flow_options!r}")
    kind, items, video = _resolve(source, kind)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.ndim != 2:
            raise ValueError(f"mask must be a 2-D (height, width) array, got shape {mask.shape}")
    ctx = context if context is not None else default_context()
    bar = None
    if progress:
        import sys

        tqdm = fio._require("tqdm", "tqdm", "the progress bar").tqdm
        total = len(items) - (0 if kind == "flows" else 1) if isinstance(items, list) else None
        bar = tqdm(total=total, unit="pair", desc="trajectory", file=sys.stderr, disable=None,
                   dynamic_ncols=True)
    plan = None
    records, labels, frame_times = [], [], []
    prev = None  # (flow, motion, fields) of the previous pair
    try:
        for k, (flow, (lab0, t0), (lab1, t1), name) in enumerate(
                _pair_stream(kind, items, video, flow_options, ctx)):
            flow = _flow_array(flow, f"flow {k}" if name is None else repr(name))
            h, w = flow.shape[:2]
            if plan is None:
                plan = ctx.plan(w, h, camera, **plan_options)
                if mask is not None and mask.shape != (h, w):
                    raise ValueError(f"mask is {mask.shape[1]}x{mask.shape[0]}, the flow "
                                     f"{w}x{h}; expected a mask of the flow's size")
            elif (w, h) != (plan.width, plan.height):
                raise ValueError(f"flow {k}{'' if name is None else f' ({name})'} is {w}x{h}, "
                                 f"the first {plan.width}x{plan.height}; expected one size")
            try:
                motion = plan.estimate(flow, method=method, mask=mask, robust=robust)
            except FlowmotionError as exc:
                err = SequenceError(f"pair {k} ({lab0} -> {lab1}): {exc}")
                err.index, err.cause = k, exc
                raise err from exc
            translates = bool(motion.has_translation and not motion.weak_translation
                              and motion.model in ("translation", "general")
                              and np.linalg.norm(motion.T) > 0)
            # the scale step works on the pinhole grid, where the motion's depth
            # and weights live: a distorted camera's flow (and mask) are
            # undistorted as the plan did for the estimate (flowmotion.distortion)
            if plan.undistortion is not None:
                pin_flow = plan.undistortion.flow(flow, mask)
                pin_mask, pin_camera = None, camera.pinhole
            else:
                pin_flow, pin_mask, pin_camera = flow, mask, camera
            fields = pair_fields(pin_flow, motion, pin_camera, pin_mask, min_parallax_px)
            ratio = None
            if prev is not None and translates:
                if prev[3]:
                    ratio = scale_ratio(prev[0], prev[1], prev[2], fields, pin_camera,
                                        flow1=pin_flow, motion1=motion)
            if not labels:
                labels.append(lab0)
                frame_times.append(t0)
            labels.append(lab1)
            frame_times.append(t1)
            inliers = int(np.count_nonzero(fields.inlier))
            records.append({"index": k, "frame0": lab0, "frame1": lab1, "motion":
                            dataclasses.replace(motion, weights=None), "ratio": ratio,
                            "translates": translates, "inliers": inliers, "t0": t0, "t1": t1})
            prev = (pin_flow, motion, fields, translates)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if plan is not None:
            plan.close()
    if not records:
        raise ValueError("the sequence holds fewer than two frames (no pair)")
    n = len(labels)
    unit = "s"
    if kind == "video" and all(t is not None for t in frame_times):
        stamps = np.array(frame_times, dtype=np.float64)
    elif times is not None:
        if times.size != n:
            raise ValueError(f"times has {times.size} entries, the sequence {n} frames")
        stamps = times
    elif fps is not None:
        stamps = np.arange(n) / fps
    else:
        stamps, unit = np.arange(n, dtype=np.float64), "frame"
    for rec in records:
        rec["t0"], rec["t1"] = float(stamps[rec["index"]]), float(stamps[rec["index"] + 1])
    return _compose(records, camera, stamps, labels, method, robust, unit)


# ---------------------------------------------------------------------------
# writers (flowmotion.io.atomic_write: an old file survives a failure)
# ---------------------------------------------------------------------------
def format_of(path, format=None) -> str:
    """The output format of ``path``: ``format`` if given (checked), else by
    the name's suffix (:data:`FORMATS`); ValueError when neither tells."""
    if format is not None:
        if format not in FORMATS:
            raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
        return format
    name = os.fspath(path).lower()
    for fmt, suffixes in FORMATS.items():
        if name.endswith(suffixes):
            return fmt
    raise ValueError(f"{os.fspath(path)}: cannot tell the format from the name; use .txt or "
                     f".tum (TUM), .csv or .json, or give the format")


def _num(v):
    return repr(float(v))


def tum_text(traj: Trajectory) -> str:
    """The TUM trajectory text: one line per frame ``timestamp tx ty tz qx
    qy qz qw`` (camera-to-world, Hamilton quaternion with w last), after a
    comment line (evo skips lines starting with '#')."""
    lines = ["# timestamp tx ty tz qx qy qz qw  (flowmotion: camera-to-world, world = first "
             "camera, x right y down z forward, one global scale unknown"
             + (", time = frame index" if traj.time_unit == "frame" else "") + ")"]
    for t, p, q in zip(traj.times, traj.positions, traj.quaternions):
        lines.append(" ".join(_num(v) for v in (t, *p, *q)))
    return "\n".join(lines) + "\n"


CSV_COLUMNS = ("frame", "t", "tx", "ty", "tz", "qx", "qy", "qz", "qw", "pair", "status",
               "model", "T_x", "T_y", "T_z", "omega_x", "omega_y", "omega_z", "T_sigma_deg",
               "omega_sigma_x", "omega_sigma_y", "omega_sigma_z", "ratio", "log_ratio_sigma",
               "ratio_pixels", "scale", "log_scale_sigma", "inliers", "flags")


def csv_rows(traj: Trajectory) -> list:
    """One dict per frame (CSV_COLUMNS): the pose, and for frames 1..N the
    pair that ends there (empty for frame 0)."""
    rows = []
    for i, (lab, t, p, q) in enumerate(zip(traj.labels, traj.times, traj.positions,
                                           traj.quaternions)):
        row = {"frame": lab, "t": _num(t), "tx": _num(p[0]), "ty": _num(p[1]),
               "tz": _num(p[2]), "qx": _num(q[0]), "qy": _num(q[1]), "qz": _num(q[2]),
               "qw": _num(q[3])}
        if i > 0:
            s = traj.steps[i - 1]
            m, r = s.motion, s.ratio

            def cell(v):
                v = float(v)
                return repr(v) if math.isfinite(v) else ""

            sig = _omega_sigma(m)
            row.update({"pair": s.index, "status": s.status, "model": m.model,
                        "T_x": cell(m.T[0]), "T_y": cell(m.T[1]), "T_z": cell(m.T[2]),
                        "omega_x": cell(m.omega[0]), "omega_y": cell(m.omega[1]),
                        "omega_z": cell(m.omega[2]), "T_sigma_deg": cell(m.T_sigma_deg),
                        "omega_sigma_x": cell(sig[0]), "omega_sigma_y": cell(sig[1]),
                        "omega_sigma_z": cell(sig[2]),
                        "ratio": "" if r is None else cell(r.ratio),
                        "log_ratio_sigma": "" if r is None else cell(r.log_sigma),
                        "ratio_pixels": "" if r is None else r.n_pixels,
                        "scale": cell(s.scale), "log_scale_sigma": cell(s.log_scale_sigma),
                        "inliers": s.inliers, "flags": m.flags})
        rows.append(row)
    return rows


def csv_text(traj: Trajectory) -> str:
    """The CSV text of :func:`write_csv`."""
    import csv

    buf = _pyio.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), restval="", lineterminator="\n")
    w.writeheader()
    for row in csv_rows(traj):
        w.writerow(row)
    return buf.getvalue()


def json_text(traj: Trajectory) -> str:
    """The JSON text of :func:`write_json` (no NaN: null)."""
    return json.dumps(traj.to_dict(), allow_nan=False, indent=1) + "\n"


def trajectory_text(traj: Trajectory, format: str = "tum") -> str:
    """The file's text in ``format`` ("tum", "csv" or "json")."""
    if format not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    return {"tum": tum_text, "csv": csv_text, "json": json_text}[format](traj)


def write_tum(path, traj: Trajectory) -> None:
    """TUM trajectory file (see :func:`tum_text`)."""
    write_trajectory(path, traj, "tum")


def write_csv(path, traj: Trajectory) -> None:
    """CSV, one row per frame (:data:`CSV_COLUMNS`), R as a quaternion."""
    write_trajectory(path, traj, "csv")


def write_json(path, traj: Trajectory) -> None:
    """JSON document of :meth:`Trajectory.to_dict` (no NaN: null)."""
    write_trajectory(path, traj, "json")


def write_trajectory(path, traj: Trajectory, format: "str | None" = None) -> None:
    """Write ``traj`` as TUM (.txt, .tum), CSV (.csv) or JSON (.json), by
    ``format`` or the name; atomically (an old file survives a failure)."""
    if not isinstance(traj, Trajectory):
        raise TypeError(f"traj must be a flowmotion.sequence.Trajectory, got {traj!r}")
    fmt = format_of(path, format)
    text = trajectory_text(traj, fmt)  # all of it before the file is touched
    with fio.atomic_write(path, "w", newline="") as f:
        f.write(text)


# ---------------------------------------------------------------------------
# pictures
# ---------------------------------------------------------------------------
def plot_trajectory(traj: Trajectory, path=None, *, title=None, dpi=100):
    """A figure of the sequence over time - T, Omega (with its one-sigma
    bars where the estimates have a covariance), T_sigma, the scale |v_k|
    and the ratios with their sigma - and of the path seen from above (x
    right, z forward: the first camera's ground plane when it looks
    horizontally) and from the side (z, y down). Written through
    :func:`flowmotion.viz.save_figure` when ``path`` is given (the format
    of its name); returns the figure. Needs matplotlib."""
    fio._require("matplotlib", "matplotlib", "flowmotion.sequence.plot_trajectory")
    import matplotlib
    if path is not None:
        matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from .viz import save_figure

    steps = traj.steps
    tm = np.array([0.5 * (s.t0 + s.t1) for s in steps])
    unit = "frame" if traj.time_unit == "frame" else "s"
    T = np.array([s.motion.T for s in steps])
    om = np.array([s.motion.omega for s in steps])
    om_sig = np.array([_omega_sigma(s.motion) for s in steps])
    tsig = np.array([s.motion.T_sigma_deg for s in steps])
    fig = Figure(figsize=(13, 8))
    axs = fig.subplots(2, 3)
    colours = ("tab:red", "tab:green", "tab:blue")
    ax = axs[0, 0]
    for i, c in enumerate(colours):
        ax.plot(tm, T[:, i], "o-", ms=3, color=c, label=f"T_{'xyz'[i]}")
    ax.set_title("translation direction T (unit)")
    ax.set_xlabel(f"time ({unit})")
    ax.legend(fontsize=8)
    ax = axs[0, 1]
    for i, c in enumerate(colours):
        sig = np.where(np.isfinite(om_sig[:, i]), om_sig[:, i], 0.0)
        ax.errorbar(tm, 1e3 * om[:, i], yerr=1e3 * sig, fmt="o-", ms=3, color=c, capsize=2,
                    label=f"omega_{'xyz'[i]}")
    ax.set_title("rotation rate Omega (mrad/frame, +-1 sigma)")
    ax.set_xlabel(f"time ({unit})")
    ax.legend(fontsize=8)
    ax = axs[0, 2]
    ax.plot(tm, tsig, "o-", ms=3, color="k")
    ax.set_title("T_sigma (deg)")
    ax.set_xlabel(f"time ({unit})")
    if not np.any(tsig > 0):
        ax.text(0.5, 0.9, "no covariance in these estimates", transform=ax.transAxes,
                ha="center", va="center", fontsize=9)
    ax = axs[1, 0]
    sc = traj.scales
    lsig = np.array([s.log_scale_sigma for s in steps])
    ax.plot(tm, sc, "o-", ms=3, color="k", label="|v_k| (first pair = 1)")
    band = np.isfinite(lsig) & (sc > 0)
    if band.any():
        ax.fill_between(tm, np.where(band, sc * np.exp(-lsig), np.nan),
                        np.where(band, sc * np.exp(lsig), np.nan), color="0.8",
                        label="+-1 sigma")
    held = np.array([s.status == "held" for s in steps])
    if held.any():
        ax.plot(tm[held], sc[held], "x", color="tab:red", ms=8, label="held (unknown)")
    r, rs = traj.ratios, traj.ratio_sigmas
    ok = np.isfinite(r)
    ax2 = ax.twinx()
    ax2.errorbar(tm[ok], r[ok], yerr=(r * rs)[ok], fmt="s", ms=3, color="tab:purple",
                 capsize=2, label="ratio |v_k|/|v_k-1|")
    ax2.axhline(1.0, color="tab:purple", lw=0.5, ls=":")
    ax2.set_ylabel("ratio", color="tab:purple")
    ax.set_title("speed (units of the first pair) and ratios")
    ax.set_xlabel(f"time ({unit})")
    ax.legend(fontsize=8, loc="lower left")
    P = traj.positions
    for ax, (i, j), name in ((axs[1, 1], (0, 2), "top view (x, z)"),
                             (axs[1, 2], (2, 1), "side view (z, y down)")):
        ax.plot(P[:, i], P[:, j], "-", color="0.4")
        ax.scatter(P[:, i], P[:, j], c=traj.times, s=12, cmap="viridis", zorder=3)
        ax.plot(P[0, i], P[0, j], "k^", ms=8, label="start")
        L = 0.1 * max(traj.path_length, 1e-9)
        look = traj.rotations[:, :, 2] * L  # optical axes in the world
        ax.quiver(P[:, i], P[:, j], look[:, i], look[:, j], angles="xy", scale_units="xy",
                  scale=1, width=0.003, color="tab:orange")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("xyz"[i])
        ax.set_ylabel("xyz"[j])
        ax.set_title(name + ", optical axes")
        if j == 1:
            ax.invert_yaxis()
    fig.suptitle(title or f"trajectory: {len(steps)} pairs, method {traj.method}"
                 + (f", robust {traj.robust}" if traj.robust else "")
                 + f", path length {traj.path_length:.3g} (units of the first |T|)")
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig
