"""Lens distortion in OpenCV's model, and the flow of a distorted camera
mapped onto the pinhole model the estimators assume.

The model (OpenCV's ``cv::projectPoints`` / ``undistortPoints``, without the
tilted-sensor terms): a viewing direction (x, y, 1) in normalised pinhole
coordinates is imaged at pixel (fx xd + cx, fy yd + cy) with, r^2 = x^2 + y^2,

    R  = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
    xd = x R + 2 p1 x y + p2 (r^2 + 2 x^2) + s1 r^2 + s2 r^4
    yd = y R + p1 (r^2 + 2 y^2) + 2 p2 x y + s3 r^2 + s4 r^4

Coefficients in OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2,
s3, s4[, tau_x, tau_y]]]]): 4, 5, 8, 12 or 14 numbers; tau_x, tau_y (a
tilted sensor) must be 0.

Flow (what :class:`Undistortion` does; issue 13 item 1).  The estimators
([BH], [EB]) assume the pinhole projection: the flow of a distorted camera
is resampled onto a regular pinhole grid of the same K and size, once per
(camera, size) for the grid and then per field in vectorised numpy:

1. precomputed: for each pinhole pixel p (integer coordinates), its distorted
   location d(p) (the forward model above, closed form), the bilinear
   stencil there, and the Jacobian of d at p;
2. per field: the flow sampled bilinearly at d(p); the displaced distorted
   point d(p) + flow is undistorted (below) to p', and the pinhole flow is
   p' - p (pixels, the same K).

Invalid pinhole pixels (NaN flow, which every estimator already treats as
invalid): d(p) outside the image ([0, W-1] x [0, H-1]); p beyond the radius
where the radial mapping r -> r R(r) stops increasing (the model folds back
there: two directions image at one pixel, so no inverse) or where the
Jacobian's determinant is not positive; any of the four distorted pixels of
the bilinear stencil invalid (NaN, Inf, |value| > 1e9 as the .flo marker) or
masked out (a user's mask is in distorted pixels: a pinhole pixel is used
only when every pixel its flow is interpolated from is); an inversion that
does not converge.

Inversion: Newton's method on d(x) = q in float64.  In the flow path it
starts from the linearisation x0 = p + J(p)^-1 flow and takes two steps on
the whole field (the error squares at each: about 0.5 px -> 5e-4 px ->
1e-9 px for a 20-pixel flow at the corner of a k1 = -0.28 camera), then
checks the reprojection residual |d(x) - q| of every point and steps on with
those above ``TOL_PX`` (up to ``MAX_ITERATIONS``).  :func:`undistort_points`
starts from OpenCV's fixed-point iteration x <- (xd - delta(x)) / R(x) (5
steps, undistortPoints' default) and goes on the same way.  A point
converged outside the invertible radius (the root beyond the fold) or not
converged is NaN.  The root is the one OpenCV's undistortPoints reaches when
run to convergence (tested against it), in 2-3 Newton steps instead of the
tens of fixed-point steps a strong distortion needs.

Why on the host and not the device: it keeps the C API and every kernel
unchanged, and is shared by every method; the price is numpy's speed, a
few hundred ms per 640 x 480 field on this shared machine (README,
bench/distortion.py) against about 8 ms for an estimate.  The OpenCL pass
that normalises coordinates could do the same per pixel (one gather, three
evaluations of the model) for a fraction of that: the next step if the cost
matters.
"""
from __future__ import annotations

import math
import numbers
import threading
from collections import OrderedDict

import numpy as np

__all__ = ["DIST_NAMES", "check_coefficients", "distort_points", "undistort_points",
           "Undistortion", "undistortion", "undistort_flow", "TOL_PX", "MAX_ITERATIONS"]

DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
              "tau_x", "tau_y")
_SIZES = (4, 5, 8, 12, 14)
TOL_PX = 1e-8        # reprojection residual of a converged inversion, pixels (below
                     # float32's resolution of a 1-pixel flow, 6e-8)
MAX_ITERATIONS = 20  # Newton steps
_BAD = 1e9           # |flow| above this is the .flo files' "unknown" marker


def check_coefficients(dist) -> tuple:
    """``dist`` checked and in canonical form: a tuple of floats of the
    shortest of OpenCV's lengths (5, 8, 12) that holds every non-zero
    coefficient, or ``()`` when there is no distortion (None, empty, all
    zeros). ValueError names what was expected."""
    if dist is None:
        return ()
    if isinstance(dist, (str, bytes)) or isinstance(dist, numbers.Number):
        raise TypeError(f"dist must be a sequence of 4, 5, 8, 12 or 14 numbers (OpenCV's k1, "
                        f"k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]]), "
                        f"got {dist!r}")
    try:
        arr = np.asarray(dist)
    except Exception:
        arr = None
    if arr is None or arr.dtype.kind not in "iuf" or arr.dtype == np.bool_:
        raise TypeError(f"dist must be a sequence of real numbers (OpenCV's k1, k2, p1, p2, "
                        f"...), got {dist!r}")
    if arr.ndim == 2 and 1 in arr.shape:  # OpenCV's 1 x N or N x 1 matrices
        arr = arr.ravel()
    if arr.ndim != 1:
        raise ValueError(f"dist must be a vector (OpenCV's k1, k2, p1, p2, ...), got shape "
                         f"{arr.shape}")
    values = [float(v) for v in arr]
    if not values:
        return ()
    if len(values) not in _SIZES:
        raise ValueError(f"dist must have 4, 5, 8, 12 or 14 coefficients (OpenCV's k1, k2, p1, "
                         f"p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]]), got "
                         f"{len(values)}")
    bad = [f"{n}={v}" for n, v in zip(DIST_NAMES, values) if not math.isfinite(v)]
    if bad:
        raise ValueError(f"dist coefficients must be finite, got {', '.join(bad)}")
    if len(values) == 14 and (values[12] != 0 or values[13] != 0):
        raise ValueError(f"the tilted-sensor coefficients tau_x={values[12]}, tau_y="
                         f"{values[13]} must be 0: flowmotion models OpenCV's radial, "
                         f"tangential and thin-prism distortion, not a tilted sensor")
    values = values + [0.0] * (14 - len(values))
    last = max((i for i, v in enumerate(values) if v != 0.0), default=-1)
    if last < 0:
        return ()
    n = next(s for s in (5, 8, 12) if s > last)
    return tuple(values[:n])


def _coefficients(dist):
    d = list(dist) + [0.0] * (12 - len(dist))
    return d[:12]


def _forward(x, y, d, jacobian=False):
    """Distorted normalised (xd, yd) of normalised (x, y) (the model in the
    module's docstring), and with ``jacobian`` the four partial derivatives
    (dxd/dx, dxd/dy, dyd/dx, dyd/dy) and the radial factor's denominator.
    Terms whose coefficients are all 0 are skipped (the common 5-coefficient
    model costs about 20 array operations)."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    rational = k4 != 0 or k5 != 0 or k6 != 0
    prism = s1 != 0 or s2 != 0 or s3 != 0 or s4 != 0
    r2 = x * x + y * y
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if rational:
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        R = num / den
    else:
        den, R = 1.0, num
    xy2 = 2.0 * x * y
    xd = x * R + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * R + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    if prism:
        xd += r2 * (s1 + s2 * r2)
        yd += r2 * (s3 + s4 * r2)
    if not jacobian:
        return xd, yd
    dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    if rational:
        dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
        dR = (dnum * den - num * dden) / (den * den)   # dR / d(r^2)
    else:
        dR = dnum
    off = xy2 * dR + 2.0 * (p1 * x + p2 * y)
    a = R + 2.0 * x * x * dR + 2.0 * p1 * y + 6.0 * p2 * x
    e = R + 2.0 * y * y * dR + 6.0 * p1 * y + 2.0 * p2 * x
    b, c = off, off
    if prism:
        sx = 2.0 * (s1 + 2.0 * s2 * r2)                # d(s1 r^2 + s2 r^4) / dx = sx x
        sy = 2.0 * (s3 + 2.0 * s4 * r2)
        a, b = a + sx * x, b + sx * y
        c, e = c + sy * x, e + sy * y
    den = np.broadcast_to(den, np.shape(x))
    return xd, yd, a, b, c, e, den


def _fold_radius(d):
    """The largest normalised radius r_max up to which the radial part
    r -> r R(r^2) is increasing and R > 0 (sampled finely up to r = 8, i.e.
    83 degrees off axis; beyond its first turning point the model folds
    back and has no inverse)."""
    k1, k2, _, _, k3, k4, k5, k6 = d[:8]
    r = np.linspace(0.0, 8.0, 80001)
    r2 = r * r
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = r * num / den
        ok = (num > 0) & (den > 0) & np.isfinite(g)
    ok[1:] &= np.diff(g) > 0
    bad = np.flatnonzero(~ok)
    return float(r[bad[0] - 1]) if bad.size else float(r[-1])


def _newton(qx, qy, x, y, d, tol, r_max, full_steps=0):
    """Solve d(x, y) = (qx, qy) (normalised) by Newton's method from the
    start (x, y); returns x, y with NaN where it did not converge to
    |residual| <= tol (per coordinate, normalised) within MAX_ITERATIONS
    steps, or converged outside r <= r_max (the root beyond the fold).

    ``full_steps``: that many steps first on the whole arrays without a
    check (from the flow path's linearised start two steps reach the
    tolerance almost everywhere: the error squares at each step); then each
    step checks the residual and goes on with the points not converged."""
    x = np.array(x, dtype=np.float64)
    y = np.array(y, dtype=np.float64)
    done = np.zeros(x.shape, bool)
    live = np.isfinite(qx) & np.isfinite(qy) & np.isfinite(x) & np.isfinite(y)
    for _ in range(full_steps):
        xd, yd, a, b, c, e, _ = _forward(x, y, d, jacobian=True)
        xd -= qx
        yd -= qy
        det = a * e
        det -= b * c
        x -= (e * xd - b * yd) / det
        y -= (a * yd - c * xd) / det
    active = np.flatnonzero(live & np.isfinite(x) & np.isfinite(y))
    for _ in range(MAX_ITERATIONS - full_steps + 1):
        if active.size == 0:
            break
        xa, ya = x[active], y[active]
        xd, yd = _forward(xa, ya, d)
        rx, ry = xd - qx[active], yd - qy[active]
        conv = (np.abs(rx) <= tol) & (np.abs(ry) <= tol)
        done[active[conv]] = True
        keep = ~conv
        active, xa, ya, rx, ry = active[keep], xa[keep], ya[keep], rx[keep], ry[keep]
        if active.size == 0:
            break
        _, _, a, b, c, e, _ = _forward(xa, ya, d, jacobian=True)
        det = a * e - b * c
        x[active] = xa - (e * rx - b * ry) / det
        y[active] = ya - (a * ry - c * rx) / det
        fine = np.isfinite(x[active]) & np.isfinite(y[active])
        active = active[fine]
    ok = done & (x * x + y * y <= r_max * r_max)
    x[~ok] = np.nan
    y[~ok] = np.nan
    return x, y


def _pixel_tol(camera):
    return TOL_PX / max(camera.fx, camera.fy)


def _points(points, name):
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[-1:] != (2,):
        raise ValueError(f"{name} must have shape (..., 2) (x = column, y = row in pixels), got "
                         f"{pts.shape}")
    return pts


def distort_points(points, camera) -> np.ndarray:
    """Pixels of the pinhole camera (K of ``camera``) -> where the distorted
    camera images them: (..., 2) float64 (column, row), closed form."""
    pts = _points(points, "points")
    d = _coefficients(camera.dist)
    x = (pts[..., 0] - camera.cx) / camera.fx
    y = (pts[..., 1] - camera.cy) / camera.fy
    xd, yd = _forward(x, y, d)
    return np.stack([xd * camera.fx + camera.cx, yd * camera.fy + camera.cy], axis=-1)


def undistort_points(points, camera) -> np.ndarray:
    """Distorted pixels -> pinhole pixels of the same K (as OpenCV's
    ``cv2.undistortPoints(pts, K, dist, P=K)`` run to convergence):
    (..., 2) float64, NaN where the inversion does not converge (see the
    module's docstring)."""
    pts = _points(points, "points")
    d = _coefficients(camera.dist)
    qx = (pts[..., 0].ravel() - camera.cx) / camera.fx
    qy = (pts[..., 1].ravel() - camera.cy) / camera.fy
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    x, y = qx.copy(), qy.copy()
    with np.errstate(all="ignore"):
        for _ in range(5):  # OpenCV's fixed-point start (cvUndistortPointsInternal)
            r2 = x * x + y * y
            icdist = (1 + r2 * (k4 + r2 * (k5 + r2 * k6))) / (1 + r2 * (k1 + r2 * (k2 + r2 * k3)))
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + r2 * (s1 + s2 * r2)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + r2 * (s3 + s4 * r2)
            nx, ny = (qx - dx) * icdist, (qy - dy) * icdist
            good = (icdist > 0) & np.isfinite(nx) & np.isfinite(ny)
            x, y = np.where(good, nx, x), np.where(good, ny, y)
        x, y = _newton(qx, qy, x, y, d, _pixel_tol(camera), _fold_radius(d))
    out = np.stack([x * camera.fx + camera.cx, y * camera.fy + camera.cy], axis=-1)
    return out.reshape(pts.shape)


class Undistortion:
    """The pinhole resampling of one distorted camera at one image size
    (see the module's docstring). ``map_x``, ``map_y`` (H, W) float64: the
    distorted pixel d(p) of each pinhole pixel (as the maps of OpenCV's
    ``initUndistortRectifyMap`` with newCameraMatrix = K); ``valid`` (H, W)
    bool: the pinhole pixels that can hold a flow; ``r_max``: the
    invertible radius (normalised). Immutable after construction; safe to
    share between threads."""

    def __init__(self, camera, width, height):
        if not camera.dist:
            raise ValueError("the camera has no distortion: nothing to undistort")
        self.camera = camera
        self.width, self.height = int(width), int(height)
        d = self._d = _coefficients(camera.dist)
        self.r_max = _fold_radius(d)
        cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                                 np.arange(height, dtype=np.float64))
        x = (cols - camera.cx) / camera.fx
        y = (rows - camera.cy) / camera.fy
        xd, yd, a, b, c, e, den = _forward(x, y, d, jacobian=True)
        mx = xd * camera.fx + camera.cx
        my = yd * camera.fy + camera.cy
        det = a * e - b * c
        valid = ((x * x + y * y <= self.r_max ** 2) & (det > 0) & (den > 0)
                 & (mx >= 0) & (mx <= width - 1) & (my >= 0) & (my <= height - 1))
        self.map_x, self.map_y, self.valid = mx, my, valid
        for arr in (mx, my, valid):
            arr.setflags(write=False)
        k = np.flatnonzero(valid.ravel())
        self._k = k
        # memory: about 90 bytes per pixel (28 MB at 640 x 480)
        px, py = mx.ravel()[k], my.ravel()[k]
        i0 = np.minimum(np.floor(px).astype(np.intp), max(width - 2, 0))
        j0 = np.minimum(np.floor(py).astype(np.intp), max(height - 2, 0))
        self._wx, self._wy = px - i0, py - j0
        self._i00 = j0 * width + i0
        if width * height < 2 ** 31:
            self._i00 = self._i00.astype(np.int32)
        self._x, self._y = x.ravel()[k], y.ravel()[k]           # p, normalised
        self._xd, self._yd = xd.ravel()[k], yd.ravel()[k]       # d(p), normalised
        dt = det.ravel()[k]
        # J(p)^-1 in normalised units, for the Newton start p + J^-1 flow
        # (float32: a start only, Newton's steps give the precision)
        self._ja = (e.ravel()[k] / dt).astype(np.float32)
        self._jb = (-b.ravel()[k] / dt).astype(np.float32)
        self._jc = (-c.ravel()[k] / dt).astype(np.float32)
        self._je = (a.ravel()[k] / dt).astype(np.float32)
        self._tol = _pixel_tol(camera)

    @property
    def n_valid(self) -> int:
        return int(self._k.size)

    def flow(self, flow, mask=None) -> np.ndarray:
        """The pinhole flow (H, W, 2) float32 of a distorted field ``flow``
        ((H, W, 2), u then v, pixels of the distorted image); ``mask``
        (H, W) in distorted pixels, non-zero = use; NaN where invalid."""
        H, W = self.height, self.width
        f = np.asarray(flow)
        if f.shape != (H, W, 2):
            raise ValueError(f"flow must have shape ({H}, {W}, 2), got {f.shape}")
        # u and v as contiguous float64 copies, invalid pixels set to NaN
        fu = f[..., 0].astype(np.float64).ravel()
        fv = f[..., 1].astype(np.float64).ravel()
        with np.errstate(invalid="ignore"):
            bad = ~((np.abs(fu) <= _BAD) & (np.abs(fv) <= _BAD))
        if mask is not None:
            m = np.asarray(mask)
            if m.shape != (H, W):
                raise ValueError(f"mask must have shape ({H}, {W}), got {m.shape}")
            bad |= m.ravel() == 0
        fu[bad] = np.nan
        fv[bad] = np.nan
        i, wx, wy = self._i00, self._wx, self._wy

        def sample(g):  # bilinear at d(p); a NaN in the stencil makes it NaN
            top = np.take(g, i)
            top += wx * (np.take(g, i + 1) - top)
            bottom = np.take(g, i + W)
            bottom += wx * (np.take(g, i + W + 1) - bottom)
            return top + wy * (bottom - top)

        cam = self.camera
        du, dv = sample(fu) / cam.fx, sample(fv) / cam.fy  # normalised displacement
        qx, qy = self._xd + du, self._yd + dv             # d(p) + flow
        x0 = self._x + self._ja * du + self._jb * dv      # linearised start
        y0 = self._y + self._jc * du + self._je * dv
        with np.errstate(all="ignore"):
            x, y = _newton(qx, qy, x0, y0, self._d, self._tol, self.r_max, full_steps=2)
        out = np.full((H * W, 2), np.nan, np.float32)
        out[self._k, 0] = (x - self._x) * cam.fx
        out[self._k, 1] = (y - self._y) * cam.fy
        return out.reshape(H, W, 2)

    def image(self, image, fill=0.0) -> np.ndarray:
        """A grey image (H, W) of the distorted camera resampled bilinearly
        onto the pinhole grid (as cv2.remap with this map), float32,
        ``fill`` outside the valid pixels."""
        H, W = self.height, self.width
        g = np.asarray(image)
        if g.shape != (H, W):
            raise ValueError(f"image must have shape ({H}, {W}), got {g.shape}")
        g = g.astype(np.float64).ravel()
        i, wx, wy = self._i00, self._wx, self._wy
        top = g[i] + wx * (g[i + 1] - g[i])
        bottom = g[i + W] + wx * (g[i + W + 1] - g[i + W])
        out = np.full(H * W, fill, np.float32)
        out[self._k] = top + wy * (bottom - top)
        return out.reshape(H, W)

    def mask(self, mask) -> np.ndarray:
        """A mask in distorted pixels resampled onto the pinhole grid
        (H, W) bool: True where every pixel of the bilinear stencil is used
        and the pinhole pixel is valid."""
        H, W = self.height, self.width
        m = np.asarray(mask)
        if m.shape != (H, W):
            raise ValueError(f"mask must have shape ({H}, {W}), got {m.shape}")
        m = (m != 0).ravel()
        i = self._i00
        out = np.zeros(H * W, bool)
        out[self._k] = m[i] & m[i + 1] & m[i + W] & m[i + W + 1]
        return out.reshape(H, W)

    def __repr__(self):
        return (f"<flowmotion Undistortion {self.width}x{self.height} {self.camera} "
                f"{self.n_valid} valid pinhole pixels>")


_cache: "OrderedDict[tuple, Undistortion]" = OrderedDict()
_cache_lock = threading.Lock()
_CACHE_SIZE = 8


def undistortion(camera, width, height) -> Undistortion:
    """The :class:`Undistortion` of (camera, width, height) from a small LRU
    cache (plans and undistort_flow share it)."""
    key = (camera, int(width), int(height))
    with _cache_lock:
        u = _cache.get(key)
        if u is not None:
            _cache.move_to_end(key)
            return u
    u = Undistortion(camera, width, height)
    with _cache_lock:
        _cache[key] = u
        _cache.move_to_end(key)
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return u


def undistort_flow(flow, camera, mask=None) -> np.ndarray:
    """The pinhole flow (H, W, 2) float32 of a distorted camera's flow
    (H, W, 2); a camera without distortion returns the flow as float32 with
    masked pixels NaN."""
    f = np.asarray(flow)
    if f.ndim != 3 or f.shape[2] != 2:
        raise ValueError(f"flow must have shape (height, width, 2), got {f.shape}")
    H, W = f.shape[:2]
    if not camera.dist:
        out = f.astype(np.float32, copy=True)
        if mask is not None:
            m = np.asarray(mask)
            if m.shape != (H, W):
                raise ValueError(f"mask must have shape ({H}, {W}), got {m.shape}")
            out[m == 0] = np.nan
        return out
    return undistortion(camera, W, H).flow(f, mask)
