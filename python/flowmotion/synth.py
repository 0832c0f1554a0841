"""Synthetic flow fields of known motion and depth, for tests and experiments.

The motion field is that of both papers, u = (1/Z) A T + B Omega ([BH] eq. 8,
[EB] eq. 1) with A = [[-1, 0, x], [0, -1, y]] and
B = [[xy, -(1 + x^2), y], [1 + y^2, -xy, -x]] in normalised coordinates, then
scaled to pixels by (fx, fy). Depth models: independent random depth per pixel
(uniform or log-uniform), a plane, and a terrain height field ray-cast from a
camera flying above it (sky at infinite depth, a Yosemite-like fly-through).
A scene may hold one independently moving region (a box with its own motion)
and outliers (pixels whose flow is replaced by random vectors).

Noise models: additive i.i.d. Gaussian on u and v with
  * sigma = rho * (mean flow vector length)   ([EB] section 2.1), or
  * sigma = s * f, i.e. s in normalised (angular) units, sigma_u = s fx and
    sigma_v = s fy (the model of Raudies & Neumann's evaluation).

Units: the field is generated with T as given; ``Scene.T`` is T / |T| and
``Scene.depth`` is Z / |T|, the "depth in units of |T| per frame" that
``Plan.depth`` returns for a correct motion. Everything is float64 except
``Scene.flow`` (float32, the library's input type). Randomness comes only from
the ``rng`` argument (a numpy Generator, or an int seed).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from ._core import Camera

__all__ = ["Scene", "MovingRegion", "motion_field", "uniform_depth", "loguniform_depth",
           "plane_depth", "terrain_depth", "parse_depth", "describe_depth", "noise_sigma", "scene",
           "earnshaw_scene", "EARNSHAW_T", "EARNSHAW_OMEGA", "PathSequence", "path_sequence",
           "natural_texture", "moved_texture_pair"]

# [EB] section 4.1: T = (-10, 0, 20) cm/s normalised, Omega = (-0.05, 0, -0.1)
EARNSHAW_T = np.array([-10.0, 0.0, 20.0]) / math.sqrt(500.0)
EARNSHAW_OMEGA = np.array([-0.05, 0.0, -0.1])


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy Generator, an int seed or None, got {rng!r}")


def _size(width, height):
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an integer, got {v!r}")
        if v < 3:
            raise ValueError(f"{name} must be at least 3 pixels, got {v}")
    return int(width), int(height)


def _vec3(name, v):
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _camera(camera, width, height, fov):
    if camera is not None and fov is not None:
        raise ValueError("give either camera or fov, not both")
    if camera is None:
        if fov is None:
            raise ValueError("give a camera (flowmotion.Camera) or fov (horizontal degrees)")
        return Camera.from_fov(width, height, float(fov))
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
    return camera


def _grid(camera, width, height):
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                             np.arange(height, dtype=np.float64))
    return (cols - camera.cx) / camera.fx, (rows - camera.cy) / camera.fy


def motion_field(camera: Camera, width: int, height: int, T, omega, depth) -> np.ndarray:
    """u = (1/Z) A T + B Omega ([EB] eq. 1) in pixels per frame, float64
    (H, W, 2). ``depth`` is (H, W) (or a scalar), positive; +inf is allowed
    (points at infinity move with the rotation only)."""
    width, height = _size(width, height)
    T, omega = _vec3("T", T), _vec3("omega", omega)
    Z = np.broadcast_to(np.asarray(depth, dtype=np.float64), (height, width))
    if np.any(~(Z > 0)):
        raise ValueError("depth must be positive (or +inf) at every pixel")
    x, y = _grid(camera, width, height)
    rho = 1.0 / Z
    a, b, c = omega
    u = rho * (-T[0] + x * T[2]) + a * x * y - b * (1 + x * x) + c * y
    v = rho * (-T[1] + y * T[2]) + a * (1 + y * y) - b * x * y - c * x
    return np.stack([u * camera.fx, v * camera.fy], axis=-1)


# -- depth models ------------------------------------------------------------
def _range(zmin, zmax):
    zmin, zmax = float(zmin), float(zmax)
    if not (0 < zmin <= zmax < math.inf):
        raise ValueError(f"depth range must satisfy 0 < zmin <= zmax < inf, got [{zmin}, {zmax}]")
    return zmin, zmax


def uniform_depth(width, height, zmin, zmax, rng=None) -> np.ndarray:
    """Independent depth per pixel, uniform in [zmin, zmax]."""
    width, height = _size(width, height)
    zmin, zmax = _range(zmin, zmax)
    return _rng(rng).uniform(zmin, zmax, size=(height, width))


def loguniform_depth(width, height, zmin, zmax, rng=None) -> np.ndarray:
    """Independent depth per pixel, log Z uniform in [log zmin, log zmax]."""
    width, height = _size(width, height)
    zmin, zmax = _range(zmin, zmax)
    return np.exp(_rng(rng).uniform(math.log(zmin), math.log(zmax), size=(height, width)))


def plane_depth(camera, width, height, normal=(0.0, 0.0, 1.0), distance=3.0) -> np.ndarray:
    """Depth of the plane n . X = d (camera frame): Z = d / (n . (x, y, 1)).
    The plane must lie in front of the camera at every pixel. Note that the
    subspace constraints vanish on a plane (1/Z is linear in x, y, so the
    translational twisted flow is a quadratic the mask annihilates): only the
    Bruss-Horn methods see its translation."""
    width, height = _size(width, height)
    n = _vec3("normal", normal)
    x, y = _grid(camera, width, height)
    denom = (n[0] * x + n[1] * y + n[2]) / float(distance)
    if np.any(~(denom > 0)):
        raise ValueError("the plane is not in front of the camera at every pixel "
                         "(n . (x, y, 1) / d must be positive): tilt it less")
    return 1.0 / denom


def _terrain_waves(g, amplitude, wavelength, octaves):
    """The random sinusoids of a terrain: a list of (amplitude, kx, kz,
    phase) and the largest height they reach (``hmax``)."""
    # amplitudes sum to < 1 over the octaves: sum 2^-k / norm
    amps = np.array([0.5 ** k for k in range(int(octaves))])
    amps *= amplitude / (2.0 * amps.sum())  # two sinusoids per octave
    waves = []
    for k, amp in enumerate(amps):
        for _ in range(2):
            theta = g.uniform(0, 2 * math.pi)
            kk = 2 * math.pi / (wavelength * 0.5 ** k)
            waves.append((amp, kk * math.cos(theta), kk * math.sin(theta),
                          g.uniform(0, 2 * math.pi)))
    return waves, float(amps.sum() * 2)


def _terrain_cast(dx, dy, dz, origin, waves, hmax, altitude, max_distance):
    """Ray parameter t of the first hit of the rays origin + t (dx, dy, dz)
    (world frame: X right, Y down, Z forward; ground at Y = altitude - h(X,
    Z)) with the terrain, +inf where a ray misses it within ``max_distance``
    (the sky). The origin must lie above every hill (Y < altitude - hmax).
    Each ray is marched in 64 steps over the height band and refined by 40
    bisections, vectorised over the rays."""
    ox, oy, oz = (float(v) for v in origin)

    def ground_minus_ray(t, dx, dy, dz):
        X, Y, Zw = ox + t * dx, oy + t * dy, oz + t * dz
        h = np.zeros_like(t)
        for amp, kx, kz, ph in waves:
            h += amp * np.sin(kx * X + kz * Zw + ph)
        return (altitude - h) - Y  # > 0 above the ground, <= 0 at or below it

    Z = np.full(dx.shape, np.inf)
    down = dy > 0
    # the ray can only meet the ground where altitude - hmax <= Y <= altitude + hmax
    t0 = np.where(down, (altitude - hmax - oy) / np.where(down, dy, 1.0), np.inf)
    t1 = np.where(down, (altitude + hmax - oy) / np.where(down, dy, 1.0), np.inf)
    dist = np.sqrt(dx * dx + dy * dy + dz * dz)  # |ray| per unit t
    t1 = np.minimum(t1, max_distance / dist)
    idx = np.nonzero(down & (t0 < t1))[0]
    if idx.size:
        a_dx, a_dy, a_dz = dx[idx], dy[idx], dz[idx]
        lo, hi_ = t0[idx], t1[idx]
        steps = 64
        prev_t = lo
        prev_f = ground_minus_ray(prev_t, a_dx, a_dy, a_dz)
        hit_lo = np.full(idx.size, np.nan)
        hit_hi = np.full(idx.size, np.nan)
        for s in range(1, steps + 1):
            t = lo + (hi_ - lo) * (s / steps)
            f = ground_minus_ray(t, a_dx, a_dy, a_dz)
            new = np.isnan(hit_lo) & (prev_f > 0) & (f <= 0)
            hit_lo[new], hit_hi[new] = prev_t[new], t[new]
            # a ray that starts below the surface band cannot: t0 is above all hills
            prev_t, prev_f = t, f
        ok = ~np.isnan(hit_lo)
        a, b = hit_lo[ok], hit_hi[ok]
        ex, ey, ez = a_dx[ok], a_dy[ok], a_dz[ok]
        for _ in range(40):
            m = 0.5 * (a + b)
            above = ground_minus_ray(m, ex, ey, ez) > 0
            a = np.where(above, m, a)
            b = np.where(above, b, m)
        Z[idx[ok]] = 0.5 * (a + b)
    return Z


def _check_terrain(amplitude, altitude, wavelength, max_distance, octaves):
    if not (0 < amplitude < altitude):
        raise ValueError("terrain amplitude must be positive and below the altitude "
                         f"(the camera must fly above every hill), got {amplitude} vs {altitude}")
    if not (wavelength > 0 and max_distance > altitude and octaves >= 1):
        raise ValueError("need wavelength > 0, max_distance > altitude, octaves >= 1")


def terrain_depth(camera, width, height, *, altitude=1.0, pitch_deg=8.0, amplitude=0.35,
                  wavelength=3.0, octaves=4, max_distance=60.0, rng=None) -> np.ndarray:
    """Depth of a height field seen by a camera flying over it, pitched down
    by ``pitch_deg`` from the horizontal: a sum of ``octaves`` random-phase
    sinusoid pairs (wavelength halving, amplitude halving per octave) around
    ground level ``altitude`` below the camera. Rays that miss the ground
    within ``max_distance`` (the sky above the horizon) get depth +inf.
    Each ray is marched in 64 steps over the height band and refined by 40
    bisections, vectorised over the pixels."""
    width, height = _size(width, height)
    _check_terrain(amplitude, altitude, wavelength, max_distance, octaves)
    waves, hmax = _terrain_waves(_rng(rng), amplitude, wavelength, octaves)
    x, y = _grid(camera, width, height)
    p = math.radians(pitch_deg)
    # camera ray (x, y, 1) rotated about the X axis to the world frame
    dx = x.ravel()
    dy = (y * math.cos(p) + math.sin(p)).ravel()
    dz = (-y * math.sin(p) + math.cos(p)).ravel()
    # camera z of the point t (x, y, 1) is t
    Z = _terrain_cast(dx, dy, dz, (0.0, 0.0, 0.0), waves, hmax, altitude, max_distance)
    return Z.reshape(height, width)


def parse_depth(spec: str) -> Callable:
    """A depth model from a command-line string, returned as
    ``f(camera, width, height, rng) -> depth``:
    ``uniform:ZMIN:ZMAX``, ``loguniform:ZMIN:ZMAX``, ``plane:NX:NY:NZ:D``,
    ``terrain[:ALTITUDE[:PITCH_DEG]]``."""
    if not isinstance(spec, str):
        raise TypeError(f"depth spec must be a string, got {spec!r}")
    name, *args = spec.split(":")
    try:
        vals = [float(a) for a in args]
    except ValueError:
        raise ValueError(f"depth spec {spec!r}: the parameters must be numbers") from None
    forms = {"uniform": (2, 2), "loguniform": (2, 2), "plane": (4, 4), "terrain": (0, 2)}
    if name not in forms:
        raise ValueError(f"unknown depth model {name!r} in {spec!r}; expected uniform:ZMIN:ZMAX, "
                         "loguniform:ZMIN:ZMAX, plane:NX:NY:NZ:D or terrain[:ALT[:PITCH]]")
    lo, hi = forms[name]
    if not lo <= len(vals) <= hi:
        raise ValueError(f"depth spec {spec!r}: {name} takes {lo}..{hi} parameters")
    if name == "uniform":
        return lambda cam, w, h, rng: uniform_depth(w, h, vals[0], vals[1], rng)
    if name == "loguniform":
        return lambda cam, w, h, rng: loguniform_depth(w, h, vals[0], vals[1], rng)
    if name == "plane":
        return lambda cam, w, h, rng: plane_depth(cam, w, h, vals[:3], vals[3])
    kw = {}
    if len(vals) > 0:
        kw["altitude"] = vals[0]
        kw["amplitude"] = 0.35 * vals[0]
    if len(vals) > 1:
        kw["pitch_deg"] = vals[1]
    return lambda cam, w, h, rng: terrain_depth(cam, w, h, rng=rng, **kw)


def describe_depth(spec: str) -> str:
    """Human-readable form of a ``parse_depth`` string, for reports."""
    parse_depth(spec)  # validates
    name, *a = spec.split(":")
    if name == "uniform":
        return f"independent per pixel, uniform in [{a[0]}, {a[1]}] (units of |T|)"
    if name == "loguniform":
        return f"independent per pixel, log-uniform in [{a[0]}, {a[1]}] (units of |T|)"
    if name == "plane":
        return f"plane n . X = d, n = ({a[0]}, {a[1]}, {a[2]}), d = {a[3]} (units of |T|)"
    return "terrain height field seen from above (sky at infinity), " + (
        f"altitude {a[0]}" if a else "altitude 1") + (f", pitch {a[1]} deg" if len(a) > 1 else "")


# -- noise -------------------------------------------------------------------
def noise_sigma(clean, camera, rho=None, s=None) -> tuple:
    """(sigma_u, sigma_v) in pixels: rho times the mean flow vector length of
    ``clean`` over its finite pixels ([EB] 2.1), or s * (fx, fy)."""
    if rho is not None and s is not None:
        raise ValueError("give either rho (fraction of the mean flow length) or s (normalised "
                         "units, sigma = s f), not both")
    if rho is None and s is None:
        return (0.0, 0.0)
    val = float(rho if rho is not None else s)
    if not (val >= 0 and math.isfinite(val)):
        raise ValueError(f"noise level must be finite and >= 0, got {val}")
    if s is not None:
        return (val * camera.fx, val * camera.fy)
    lengths = np.hypot(clean[..., 0], clean[..., 1])
    ok = np.isfinite(lengths)
    if not ok.any():
        raise ValueError("no finite flow vector to measure the mean flow length on")
    sig = val * float(np.mean(lengths[ok]))
    return (sig, sig)


@dataclasses.dataclass(frozen=True)
class MovingRegion:
    """An independently moving box rows [row0, row1) x cols [col0, col1)
    with its own motion relative to the camera (T in the scene's units,
    not normalised) and optionally its own depth (scalar or array; default:
    the scene's depth there)."""

    box: tuple
    T: tuple = (0.0, 0.0, 0.0)
    omega: tuple = (0.0, 0.0, 0.0)
    depth: object = None


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A synthetic field. ``flow`` float32 (H, W, 2) with noise and outliers;
    ``clean`` the exact field (float64, the moving region included); ``T``
    unit; ``omega`` rad/frame; ``depth`` (H, W) in units of |T| (+inf: at
    infinity); ``moving`` / ``outliers`` bool masks; ``sigma`` the noise
    std (u, v) in pixels."""

    flow: np.ndarray
    clean: np.ndarray
    T: np.ndarray
    omega: np.ndarray
    depth: np.ndarray
    camera: Camera
    moving: np.ndarray
    outliers: np.ndarray
    sigma: tuple
    outlier_scale: float = 0.0

    @property
    def width(self) -> int:
        return self.flow.shape[1]

    @property
    def height(self) -> int:
        return self.flow.shape[0]

    @property
    def rigid(self) -> np.ndarray:
        """Pixels that follow the camera motion: not moving, not outliers."""
        return ~self.moving & ~self.outliers

    def trials(self, n: int, rng=None) -> np.ndarray:
        """``n`` independent noisy copies of the clean field, float32
        (n, H, W, 2): fresh Gaussian noise (and fresh outlier values at the
        scene's outlier pixels) for each, drawn in one batch."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        g = _rng(rng)
        out = np.empty((int(n),) + self.clean.shape, dtype=np.float32)
        sig = np.asarray(self.sigma, dtype=np.float64)
        noise = g.standard_normal(out.shape)
        noise *= sig
        noise += self.clean
        out[...] = noise
        if self.outliers.any():
            k = int(self.outliers.sum())
            out[:, self.outliers] = g.uniform(-self.outlier_scale, self.outlier_scale,
                                              (int(n), k, 2))
        return out


def scene(width=64, height=64, camera=None, *, fov=None, T=(0.0, 0.0, 1.0),
          omega=(0.0, 0.0, 0.0), depth="uniform:2:4", moving=None, outliers=0.0,
          outlier_scale=3.0, rho=None, s=None, rng=None) -> Scene:
    """A scene of known motion. ``camera`` (flowmotion.Camera) or ``fov``
    (horizontal degrees, square pixels, centred). ``depth``: a
    ``parse_depth`` string, a callable ``f(camera, w, h, rng)`` or an (H, W)
    array, in the units of T. ``moving``: a MovingRegion. ``outliers``: the
    fraction of pixels replaced by vectors uniform in
    [-a, a]^2, a = outlier_scale * mean flow length. Noise: ``rho`` (fraction
    of the mean flow length, [EB] 2.1) or ``s`` (sigma = s f)."""
    width, height = _size(width, height)
    cam = _camera(camera, width, height, fov)
    g = _rng(rng)
    T = _vec3("T", T)
    omega = _vec3("omega", omega)
    if isinstance(depth, str):
        Z = parse_depth(depth)(cam, width, height, g)
    elif callable(depth):
        Z = depth(cam, width, height, g)
    else:
        Z = depth
    Z = np.array(Z, dtype=np.float64)
    if Z.shape != (height, width):
        raise ValueError(f"depth must have shape ({height}, {width}), got {Z.shape}")
    if np.any(~(Z > 0)):
        raise ValueError("depth must be positive (or +inf) at every pixel")
    clean = motion_field(cam, width, height, T, omega, Z)
    moving_mask = np.zeros((height, width), dtype=bool)
    if moving is not None:
        if not isinstance(moving, MovingRegion):
            raise TypeError(f"moving must be a synth.MovingRegion, got {moving!r}")
        try:
            r0, r1, c0, c1 = (int(v) for v in moving.box)
        except (TypeError, ValueError):
            raise ValueError("MovingRegion.box must be (row0, row1, col0, col1)") from None
        if not (0 <= r0 < r1 <= height and 0 <= c0 < c1 <= width):
            raise ValueError(f"MovingRegion.box {moving.box} is empty or outside the "
                             f"{height} x {width} image")
        moving_mask[r0:r1, c0:c1] = True
        Zm = Z if moving.depth is None else np.broadcast_to(
            np.asarray(moving.depth, dtype=np.float64), Z.shape)
        own = motion_field(cam, width, height, moving.T, moving.omega, Zm)
        clean[moving_mask] = own[moving_mask]
    sigma = noise_sigma(clean, cam, rho=rho, s=s)
    if not (0 <= float(outliers) < 1):
        raise ValueError(f"outliers must be a fraction in [0, 1), got {outliers}")
    n_out = int(round(float(outliers) * width * height))
    out_mask = np.zeros(width * height, dtype=bool)
    if n_out:
        out_mask[g.choice(width * height, size=n_out, replace=False)] = True
    out_mask = out_mask.reshape(height, width)
    lengths = np.hypot(clean[..., 0], clean[..., 1])
    a = float(outlier_scale) * float(np.mean(lengths[np.isfinite(lengths)]))
    flow = clean + g.standard_normal(clean.shape) * np.asarray(sigma)
    if n_out:
        flow[out_mask] = g.uniform(-a, a, (n_out, 2))
    speed = float(np.linalg.norm(T))
    T_unit = T / speed if speed > 0 else T.copy()
    return Scene(flow=flow.astype(np.float32), clean=clean, T=T_unit, omega=omega,
                 depth=Z / speed if speed > 0 else Z, camera=cam, moving=moving_mask,
                 outliers=out_mask, sigma=tuple(float(v) for v in sigma), outlier_scale=a)


def earnshaw_scene(depth="uniform:2:4", rho=None, rng=None, width=64, height=64) -> Scene:
    """[EB] section 4.1: 64 x 64 pixels of 0.1 mm behind a 16 mm lens
    (f = 160 px, principal point at the centre), T = (-10, 0, 20) normalised,
    Omega = (-0.05, 0, -0.1) rad/frame. The paper does not give its depths;
    the default draws them independently per pixel, uniform in [2, 4]
    (units of |T|)."""
    cam = Camera(160.0, 160.0, 0.5 * (width - 1), 0.5 * (height - 1))
    return scene(width, height, cam, T=EARNSHAW_T, omega=EARNSHAW_OMEGA, depth=depth, rho=rho,
                 rng=rng)


@dataclasses.dataclass(frozen=True, eq=False)
class PathSequence:
    """A camera flying over one terrain along a known path (see
    :func:`path_sequence`). ``flows`` float32 (N, H, W, 2) with noise,
    ``clean`` float64; ``depths`` (N + 1, H, W): the z-depth of every
    frame's pixels in the scene's units (+inf: sky); ``rotations`` (N + 1,
    3, 3) and ``positions`` (N + 1, 3): camera-to-world poses, world = the
    first camera's frame (x right, y down, z forward); per pair k (frames
    k -> k + 1): ``T`` unit (N, 3) and ``speeds`` |v_k| (N,), the body-frame
    velocity v_k = speeds[k] T[k] held over the frame, and ``omega`` (N, 3)
    rad/frame; ``sigma`` the noise std (u, v) in pixels."""

    flows: np.ndarray
    clean: np.ndarray
    depths: np.ndarray
    rotations: np.ndarray
    positions: np.ndarray
    T: np.ndarray
    speeds: np.ndarray
    omega: np.ndarray
    camera: Camera
    sigma: tuple


def path_sequence(width=160, height=120, camera=None, *, fov=None, velocities, omegas,
                  altitude=1.0, pitch_deg=30.0, amplitude=0.3, wavelength=3.0, octaves=4,
                  max_distance=60.0, flow="displacement", rho=None, s=None,
                  rng=None) -> PathSequence:
    """Flow fields of a camera moving over a terrain (as :func:`terrain_depth`:
    random-phase sinusoids around ground level ``altitude`` below the first
    camera, which is pitched down by ``pitch_deg``), one per pair k with the
    body-frame velocity ``velocities[k]`` (scene units per frame, (N, 3))
    and rotation rate ``omegas[k]`` (rad/frame, (N, 3)) held over the frame:
    the poses compose as g_k+1 = g_k exp(v_k, Omega_k) in SE(3)
    (:func:`flowmotion.sequence.se3_exp`), every frame's depth is ray-cast
    from its own pose into the same terrain (so consecutive depth maps are
    consistent). Flow k: ``flow="displacement"`` (the default) is where
    each pixel's scene point of frame k appears in frame k+1, minus the
    pixel (what an optical-flow method measures: exact correspondences,
    so the instantaneous model of the estimators is a first-order
    approximation of it); ``flow="instantaneous"`` is the field u = (1/Z_k)
    A v_k + B Omega_k of frame k ([EB] eq. 1; Z_k in scene units, so |v_k|
    is in the flow), which the estimators fit exactly but whose x + u is a
    first-order approximation of the correspondence. Sky pixels move with
    the rotation only. Noise as :func:`scene` (``rho`` of the mean flow
    length, per field, or ``s`` f); seeded by ``rng``."""
    from .sequence import se3_exp

    width, height = _size(width, height)
    cam = _camera(camera, width, height, fov)
    g = _rng(rng)
    vel = np.asarray(velocities, dtype=np.float64)
    om = np.asarray(omegas, dtype=np.float64)
    if vel.ndim != 2 or vel.shape[1] != 3 or vel.shape != om.shape or not len(vel):
        raise ValueError(f"velocities and omegas must both be (N, 3) with N >= 1, got "
                         f"{vel.shape} and {om.shape}")
    if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(om))):
        raise ValueError("velocities and omegas must be finite")
    speeds = np.linalg.norm(vel, axis=1)
    if np.any(speeds <= 0):
        raise ValueError("every velocity must be non-zero (a pair without translation has no "
                         "scale)")
    _check_terrain(amplitude, altitude, wavelength, max_distance, octaves)
    waves, hmax = _terrain_waves(g, amplitude, wavelength, octaves)
    p = math.radians(pitch_deg)
    # camera-0 frame -> terrain frame: the rotation about X of terrain_depth
    M = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(p), math.sin(p)],
                  [0.0, -math.sin(p), math.cos(p)]])
    x, y = _grid(cam, width, height)
    rays = np.stack([x.ravel(), y.ravel(), np.ones(x.size)])  # (3, H W), z = 1
    Rs, ps = [np.eye(3)], [np.zeros(3)]
    for v, w in zip(vel, om):
        dR, dp = se3_exp(v, w)
        ps.append(ps[-1] + Rs[-1] @ dp)
        Rs.append(Rs[-1] @ dR)
    depths = []
    for R, pos in zip(Rs, ps):
        origin = M @ pos
        if not origin[1] < altitude - hmax:
            raise ValueError(f"the path goes below the hilltops (camera at terrain height "
                             f"{origin[1]:.3g}, hills reach {altitude - hmax:.3g}): fly higher "
                             f"or shorter")
        d = M @ R @ rays  # t (x, y, 1) in camera k: t is camera k's z
        depths.append(_terrain_cast(d[0], d[1], d[2], origin, waves, hmax, altitude,
                                    max_distance).reshape(height, width))
    if flow == "instantaneous":
        clean = np.stack([motion_field(cam, width, height, v, w, Z)
                          for v, w, Z in zip(vel, om, depths[:-1])])
    elif flow == "displacement":
        clean = np.empty((len(vel), height, width, 2))
        for k, (v, w) in enumerate(zip(vel, om)):
            dR, dp = se3_exp(v, w)
            Z = depths[k].ravel()
            sky = ~np.isfinite(Z)
            # X_k+1 = dR^T (X_k - dp); a point at infinity keeps its direction
            X = np.where(sky, rays, rays * np.where(sky, 1.0, Z))
            X1 = dR.T @ (X - np.where(sky, 0.0, 1.0)[None, :] * dp[:, None])
            if np.any(X1[2] <= 0):
                raise ValueError(f"pair {k}: a scene point passes behind the camera; move "
                                 f"less per frame")
            x1, y1 = X1[0] / X1[2], X1[1] / X1[2]
            clean[k, ..., 0] = ((x1 - rays[0]) * cam.fx).reshape(height, width)
            clean[k, ..., 1] = ((y1 - rays[1]) * cam.fy).reshape(height, width)
    else:
        raise ValueError(f"flow must be 'displacement' or 'instantaneous', got {flow!r}")
    flows = np.empty(clean.shape, dtype=np.float32)
    sig = (0.0, 0.0)
    for k in range(len(vel)):
        sig = noise_sigma(clean[k], cam, rho=rho, s=s)
        flows[k] = clean[k] + g.standard_normal(clean[k].shape) * np.asarray(sig)
    return PathSequence(flows=flows, clean=clean, depths=np.stack(depths),
                        rotations=np.stack(Rs), positions=np.stack(ps),
                        T=vel / speeds[:, None], speeds=speeds, omega=om.copy(), camera=cam,
                        sigma=tuple(float(v) for v in sig))


def natural_texture(x, y, seed, waves=160) -> np.ndarray:
    """A natural-looking random image evaluated exactly at real positions
    (x, y) (arrays of one shape, pixels): plane waves of periods log-uniform
    in 4..160 px with amplitudes proportional to the period (a 1/f amplitude
    spectrum), so that no shift of tens of pixels repeats it. For testing
    optical flow on frames whose true flow is known exactly."""
    rng = np.random.default_rng(seed)
    period = 4.0 * np.exp(rng.uniform(0, np.log(40.0), waves))
    theta = rng.uniform(0, 2 * np.pi, waves)
    phase = rng.uniform(0, 2 * np.pi, waves)
    amp = period / 160 * rng.uniform(0.5, 1.5, waves)
    k = 2 * np.pi / period
    out = np.zeros(np.shape(x))
    for i in range(waves):
        out += amp[i] * np.sin(k[i] * np.cos(theta[i]) * x + k[i] * np.sin(theta[i]) * y
                               + phase[i])
    return out


def moved_texture_pair(shape, seed, shift=(0.0, 0.0), zoom=1.0, rot_deg=0.0) -> tuple:
    """Two frames of ``natural_texture`` (shape = (height, width)): frame0
    the texture, frame1 it moved by x -> c + zoom R(rot_deg) (x - c) + shift
    (c the image centre), both rendered exactly. Returns (frame0, frame1,
    the true (H, W, 2) flow of frame0's pixels, the mask of pixels whose
    x + flow lies inside the frame: elsewhere frame1 has no match)."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    a = np.radians(rot_deg)
    A = zoom * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Ai = np.linalg.inv(A)
    dx, dy = cols - c[0] - shift[0], rows - c[1] - shift[1]
    f0 = natural_texture(cols, rows, seed)
    f1 = natural_texture(Ai[0, 0] * dx + Ai[0, 1] * dy + c[0],
                         Ai[1, 0] * dx + Ai[1, 1] * dy + c[1], seed)
    px, py = cols - c[0], rows - c[1]
    u = A[0, 0] * px + A[0, 1] * py + c[0] + shift[0] - cols
    v = A[1, 0] * px + A[1, 1] * py + c[1] + shift[1] - rows
    inside = (cols + u >= 0) & (cols + u <= w - 1) & (rows + v >= 0) & (rows + v <= h - 1)
    return f0, f1, np.stack([u, v], -1), inside
