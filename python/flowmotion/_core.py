"""The Python face of libflowmotion: Camera, Context, Plan, Motion.

Arrays are checked here before any C call: flow is (H, W, 2) (``layout="hw2"``,
the C library's interleaved u, v) or, when the caller says so, (2, H, W)
planes (``layout="2hw"``) with the components in the order ``order="uv"`` or
``"vu"``; nothing is guessed from the shape. An array already in the C
layout (C-contiguous native float32, u first) is passed without a copy;
another dtype, order or layout is converted in one copy; anything else is
refused with a message naming the layout expected.

Lifetimes (issue 10): a Plan or FlowPlan holds a strong reference to its
Context and the Context only a weak set of its plans, so there is no
reference cycle and dropping the last reference frees the OpenCL objects at
once (the C plan's destructor also keeps the C context alive until it has
run). Each handle has a lock taken by every C call and by close(): close()
waits for a call in flight, a later call raises ValueError. Handles cannot be
copied or pickled (they own device buffers). A process forked after OpenCL
was initialised here raises errors.ForkError at every call (PoCL hangs there).
"""
from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
import numbers
import os
import re
import threading
import weakref
from collections import OrderedDict

import numpy as np

from . import distortion as _distortion
from . import errors
from ._flowmotion_cffi import ffi, lib

__all__ = ["Camera", "Context", "Plan", "Motion", "estimate", "estimate_many", "METHODS",
           "LAYOUTS", "list_devices", "default_context"]

ROBUST_LOSSES = {"cauchy": 1, "huber": 2, "tukey": 3}


def _auto_robust_message(method, robust):
    """The message for a loss fm_plan_estimate_robust refuses with `method`
    (robust.c: auto is robust by construction and takes only Tukey), or None.
    Checked here too, so that estimate_many refuses the combination before it
    reads a field."""
    if method == "auto" and robust not in (None, "tukey"):
        return (f"method 'auto' is robust by construction (least median of squares, then "
                f"Tukey's biweight): robust must be None or 'tukey', got {robust!r}")
    return None

# Flow layouts (one field): "hw2" = (H, W, 2) with u, v interleaved per pixel
# (the C library's, OpenCV's and the .flo files'); "2hw" = (2, H, W), one
# plane per component (torchvision's RAFT: (2, H, W), horizontal first;
# scikit-image's optical_flow_tvl1 / optical_flow_ilk: (image.ndim, M, N),
# "the estimated optical flow components for each axis", i.e. rows first:
# (v, u), so order="vu"). estimate_many also takes "nhw2" / "n2hw", the same
# with the leading field axis.
LAYOUTS = ("hw2", "2hw")
ORDERS = ("uv", "vu")


def _library_methods() -> tuple:
    """The method names the C library knows (fm_method_name over the ids), in
    id order: the one list of methods, not repeated here."""
    names = []
    for mid in range(64):  # a pure C function: no OpenCL, safe at import
        name = lib.fm_method_name(mid)
        if name != ffi.NULL:
            names.append(ffi.string(name).decode())
    return tuple(names)


METHODS = _library_methods()
DEFAULT_METHOD = "auto"


def _check(status: int) -> None:
    """Turn a C status into the matching exception (one place for all)."""
    if status == lib.FM_OK:
        return
    message = ffi.string(lib.fm_last_error()).decode("utf-8", "replace")
    if not message:
        message = ffi.string(lib.fm_status_string(status)).decode()
    if status == lib.FM_ERR_OUT_OF_MEMORY:
        raise MemoryError(message)
    cls = errors._BY_CODE.get(int(status), errors.FlowmotionError)
    raise cls(message, code=int(status), cl_code=int(lib.fm_last_cl_error()))


# -- fork ----------------------------------------------------------------------
# PoCL cannot run in a child forked after the parent initialised OpenCL (its
# worker threads and locks do not survive fork(): fm_plan_create hangs). The
# first call that may initialise OpenCL (Context(), list_devices()) sets
# _opencl_used; a fork after that marks the child, where every creation and
# call raises ForkError at once and the destructors skip the C library (the
# child leaks the parent's handles instead of hanging in them).
_opencl_used = False
_forked = False
_FORK_MESSAGE = (
    "flowmotion cannot run in a process forked after its parent initialised OpenCL "
    "(PoCL hangs in such a child): start worker processes with multiprocessing's 'spawn' "
    "(or 'forkserver') start method, e.g. multiprocessing.get_context('spawn'), or fork "
    "them before the parent creates its first flowmotion.Context")


def _check_fork() -> None:
    if _forked:
        raise errors.ForkError(_FORK_MESSAGE, code=15)


def _use_opencl() -> None:
    """Called right before a C call that may initialise OpenCL."""
    global _opencl_used
    _check_fork()
    _opencl_used = True


def _after_fork_in_child() -> None:
    global _forked, _default_lock
    if _opencl_used:
        _forked = True
    # another thread of the parent may have held the lock at the fork
    _default_lock = threading.Lock()
    _plan_cache.clear()  # their destructors skip the C library in a forked child


os.register_at_fork(after_in_child=_after_fork_in_child)


def _destructor(destroy, keep=None):
    """The ffi.gc destructor of a C handle: ``destroy(ptr)`` unless this is a
    forked child. ``keep`` (the C context of a plan) stays referenced until
    the plan is destroyed, whatever order Python frees the objects in."""
    def run(ptr, _keep=keep):
        if not _forked:
            destroy(ptr)
    return run


def _no_copy(kind, how, instead):
    why = ("that a copy would share (and free twice)" if how == "copy"
           else "that cannot leave this process")
    return TypeError(f"cannot {how} a flowmotion.{kind}: it owns OpenCL device buffers {why}; "
                     f"{instead}")


def _real(name, value):
    """A real number (int, float, numpy real; not bool or str) as float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


@dataclasses.dataclass(frozen=True, repr=False)
class Camera:
    """Pinhole intrinsics in pixels: fx, fy > 0, principal point (cx, cy),
    OpenCV's pixel convention (the top-left pixel's centre at (0, 0)); and
    optionally lens distortion ``dist`` in OpenCV's model and order (k1,
    k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4]]]; see
    flowmotion.distortion), kept in canonical form: the shortest of 5, 8,
    12 coefficients holding the non-zero ones, ``()`` for none. The flow of
    a camera with distortion is resampled onto the pinhole grid of the same
    K before estimation (Plan, estimate, estimate_many). Immutable and
    hashable (the plan caches key on it)."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple = ()

    def __post_init__(self):
        for name in ("fx", "fy", "cx", "cy"):
            value = _real(f"Camera.{name}", getattr(self, name))
            if not math.isfinite(value):
                raise errors.InvalidArgumentError(f"Camera.{name} must be finite, got {value}",
                                                  code=2)
            object.__setattr__(self, name, value)
        if self.fx <= 0 or self.fy <= 0:
            raise errors.InvalidArgumentError(
                f"Camera focal lengths must be positive, got fx={self.fx} fy={self.fy}", code=2)
        try:
            dist = _distortion.check_coefficients(self.dist)
        except ValueError as exc:
            raise errors.InvalidArgumentError(f"Camera: {exc}", code=2) from None
        except TypeError as exc:
            raise TypeError(f"Camera: {exc}") from None
        object.__setattr__(self, "dist", dist)

    @classmethod
    def from_K(cls, K, dist=None) -> "Camera":
        """The camera of a 3 x 3 intrinsic matrix [[fx, 0, cx], [0, fy, cy],
        [0, 0, 1]] (array-like, as OpenCV's calibrateCamera returns it) and
        optional distortion coefficients in OpenCV's order. A skew K[0][1]
        != 0 (not in this pinhole model) or a last row other than (0, 0, 1)
        raises ValueError."""
        try:
            arr = np.asarray(K)
        except Exception:
            arr = None
        if arr is None or arr.dtype.kind not in "iuf" or arr.dtype == np.bool_:
            raise TypeError(f"K must be a 3 x 3 array of real numbers [[fx, 0, cx], [0, fy, "
                            f"cy], [0, 0, 1]], got {K!r}")
        if arr.shape != (3, 3):
            raise errors.InvalidArgumentError(
                f"K must be a 3 x 3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got shape "
                f"{arr.shape}", code=2)
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            raise errors.InvalidArgumentError(f"K must be finite, got {arr.tolist()}", code=2)
        if arr[1, 0] != 0 or arr[2, 0] != 0 or arr[2, 1] != 0 or arr[2, 2] != 1:
            raise errors.InvalidArgumentError(
                f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (K[1][0] = 0 and last row "
                f"(0, 0, 1); a K scaled by a factor must be divided by K[2][2]), got "
                f"{arr.tolist()}", code=2)
        if arr[0, 1] != 0:
            raise errors.InvalidArgumentError(
                f"K has a skew K[0][1] = {arr[0, 1]:g}, expected 0: flowmotion's pinhole camera "
                f"(fx, fy, cx, cy) has no skew", code=2)
        return cls(arr[0, 0], arr[1, 1], arr[0, 2], arr[1, 2], dist=dist)

    @property
    def K(self) -> np.ndarray:
        """The 3 x 3 intrinsic matrix, float64 (a new array)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return bool(self.dist)

    @property
    def pinhole(self) -> "Camera":
        """The same K without distortion (the camera the estimators see)."""
        return Camera(self.fx, self.fy, self.cx, self.cy) if self.dist else self

    def __repr__(self):
        d = f", dist={self.dist!r}" if self.dist else ""
        return f"Camera(fx={self.fx!r}, fy={self.fy!r}, cx={self.cx!r}, cy={self.cy!r}{d})"

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float) -> "Camera":
        """Square pixels, principal point at the image centre, horizontal
        field of view in degrees."""
        width = _as_int("width", width, 1)
        height = _as_int("height", height, 1)
        fov_x_deg = _real("fov_x_deg", fov_x_deg)
        if not 0 < fov_x_deg < 180:
            raise errors.InvalidArgumentError(
                f"field of view must be in (0, 180) degrees, got {fov_x_deg}", code=2)
        f = 0.5 * width / math.tan(math.radians(fov_x_deg) / 2)
        return cls(f, f, 0.5 * (width - 1), 0.5 * (height - 1))

    def _c(self):
        c = ffi.new("fm_camera *")
        c.fx, c.fy, c.cx, c.cy = self.fx, self.fy, self.cx, self.cy
        return c


def _vec(values, n):
    return np.array([values[i] for i in range(n)], dtype=np.float64)


# FM_FLAG_* bit -> name for Motion.to_dict: the names of the Motion
# properties, the rest lower-cased from the C name (read from the cffi
# module, so flags added to the header appear without a change here)
_FLAG_PROPERTY = {"HAS_T": "has_translation", "HAS_OMEGA": "has_rotation"}
_FLAG_NAMES = sorted((int(getattr(lib, n)), _FLAG_PROPERTY.get(n[8:], n[8:].lower()))
                     for n in dir(lib) if n.startswith("FM_FLAG_"))


def _flag_names(flags) -> list:
    flags = int(flags)
    names = [name for bit, name in _FLAG_NAMES if flags & bit]
    rest = flags & ~sum(bit for bit, _ in _FLAG_NAMES)
    names += [f"0x{1 << k:x}" for k in range(rest.bit_length()) if rest >> k & 1]
    return names


def _plain(value):
    """``value`` in plain JSON types: None, bool, int, float (finite, else
    None), str, lists and dicts of them; dataclasses by their fields."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            obj = value.astype(object)
            obj[~np.isfinite(value)] = None
            return obj.tolist()
        if value.dtype.kind in "biu":
            return value.tolist()
        return [_plain(v) for v in value.tolist()]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        if hasattr(value, "to_dict"):
            return value.to_dict()
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, numbers.Real):
        return _plain(float(value))
    return str(value)


@dataclasses.dataclass(frozen=True, repr=False)
class Motion:
    """One estimate. T is a unit vector (zeros if the method does not
    estimate translation), omega in rad/frame (zeros when the method assumes
    no rotation), eigenvalues ascending with eigenvectors as columns,
    condition = largest/smallest eigenvalue, residual = the method's
    minimised objective per valid pixel, in normalised units."""

    T: np.ndarray
    omega: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    condition: float
    residual: float
    n_valid: int
    method: str
    iterations: int = 0
    flags: int = 0
    n_constraints: int = 0
    sigma_n: float = 0.0
    weights: "np.ndarray | None" = None  # robust estimation: per-pixel weights in [0, 1]
    translation_evidence: float = 0.0
    # how far to trust it (see fm_motion in flowmotion.h)
    model: str = "general"               # "none", "rotation", "translation", "general"
    cov: "np.ndarray | None" = None      # 5 x 5 over (t1, t2, Omega): t along tangent's columns
    #   (None, with tangent None and T_sigma_deg, sigma_px, kappa NaN, from a plan made with
    #   covariance=False)
    tangent: "np.ndarray | None" = None  # 3 x 2: e1, e2 of T's tangent plane
    T_sigma_deg: float = 0.0             # rms angular error of T (degrees)
    sigma_px: float = 0.0                # flow noise (pixels) from the residuals
    kappa: float = 1.0                   # variance inflation for correlated residuals
    pixel_check: float = 0.0             # subspace methods: chi-square(2) against the pixel fit
    alternatives: tuple = ()             # other solutions (Motion), best first
    delta: float = 0.0                   # for an alternative: (E - E_best) / (kappa sigma^2)

    @property
    def has_translation(self) -> bool:
        return bool(self.flags & lib.FM_FLAG_HAS_T)

    @property
    def has_rotation(self) -> bool:
        return bool(self.flags & lib.FM_FLAG_HAS_OMEGA)

    @property
    def converged(self) -> bool:
        return bool(self.flags & lib.FM_FLAG_CONVERGED)

    @property
    def weak_translation(self) -> bool:
        """The flow is (close to) a pure rotation: T is not determined."""
        return bool(self.flags & lib.FM_FLAG_WEAK_TRANSLATION)

    @property
    def swapped(self) -> bool:
        return bool(self.flags & lib.FM_FLAG_SWAPPED)

    @property
    def sign_uncertain(self) -> bool:
        return bool(self.flags & lib.FM_FLAG_SIGN_UNCERTAIN)

    @property
    def inconsistent(self) -> bool:
        """Subspace methods: the pixel-level ML_2 fit refined from this T
        rejects it (``pixel_check`` above 18.42, p < 1e-4); that fit is
        ``alternatives[0]``. Typical of estimated, smooth flow, whose
        correlated errors the constraint methods' noise model lacks."""
        return bool(self.flags & lib.FM_FLAG_INCONSISTENT)

    @property
    def ambiguous(self) -> bool:
        """Another solution fits about as well (see ``alternatives``)."""
        return bool(self.flags & lib.FM_FLAG_AMBIGUOUS)

    def __repr__(self):
        def v(a, fmt):
            return "(" + ", ".join(format(x, fmt) for x in a) + ")"

        return (f"Motion(method={self.method!r}, T={v(self.T, '.6f')}, "
                f"omega={v(self.omega, '.3e')}, condition={self.condition:.3g}, "
                f"residual={self.residual:.3g}, n_valid={self.n_valid})")

    def to_dict(self, include_weights: bool = False) -> dict:
        """The estimate as plain Python types for JSON (``json.dumps(m.to_dict(),
        allow_nan=False)`` works): one key per field of the dataclass, so
        fields added later are included; arrays become (nested) lists,
        numpy numbers int/float, NaN and +-Inf None (an infinite
        ``condition`` - a singular system - is None too). ``flags`` becomes
        the list of the names of the flags set (``"has_translation"``,
        ``"converged"``, ... as the properties; ``"ambiguous"`` for 0x04; a
        bit without a name as ``"0x..."``) and ``flag_bits`` keeps the
        integer. Robust weights (an (H, W) image) are summarised in
        ``weights`` as ``{"shape", "mean", "inliers" (weight >= 0.5, the
        pixels the non-IRLS methods keep), "zero"}``, or given whole as
        nested lists with ``include_weights=True``; None without weights."""
        if not isinstance(include_weights, (bool, np.bool_)):
            raise TypeError(f"include_weights must be True or False, got {include_weights!r}")
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "flags":
                out["flags"] = _flag_names(value)
                out["flag_bits"] = int(value)
            elif field.name == "weights" and value is not None and not include_weights:
                w = np.asarray(value)
                finite = np.isfinite(w)
                out["weights"] = {
                    "shape": list(w.shape),
                    "mean": _plain(float(w[finite].mean())) if finite.any() else None,
                    "inliers": int(np.count_nonzero(w >= 0.5)),
                    "zero": int(np.count_nonzero(w == 0)),
                }
            else:
                out[field.name] = _plain(value)
        return out

    def to_opencv(self):
        """(R, t) in OpenCV's two-view convention X2 = R X1 + t (t unit):
        R = exp(-[omega]x) (Rodrigues of -omega), t = -T."""
        w = -self.omega
        theta = float(np.linalg.norm(w))
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        if theta < 1e-12:
            R = np.eye(3) + K
        else:
            K = K / theta
            R = np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * (K @ K)
        return R, -self.T.copy()

    @classmethod
    def _from_c(cls, m, method):
        """The Motion of one fm_motion (a pointer, or an element of an array)."""
        ptr = m if ffi.typeof(m).kind == "pointer" else ffi.addressof(m)
        return cls._from_c_many(ptr, 1, method)[0]

    @classmethod
    def _from_c_many(cls, out, n, method):
        """The Motions of the n fm_motion at out, read as one numpy record array
        (_MOTION_DTYPE, the struct's layout from cffi): each array of a Motion
        is a row of one array of the batch, each number a Python number. Per
        field this is ~1/5 of reading every number through cffi, which was a
        third of a batched bh-translation's time at 320 x 240."""
        if n == 0:
            return []
        rec = np.frombuffer(ffi.buffer(out, n * _MOTION_SIZE), dtype=_MOTION_DTYPE)
        T, omega = rec["T"].copy(), rec["omega"].copy()
        evals, evecs = rec["eigenvalues"].copy(), rec["eigenvectors"].reshape(n, 3, 3).copy()
        cov = rec["cov"].reshape(n, 5, 5).copy()
        tangent = rec["tangent"].reshape(n, 2, 3).copy().transpose(0, 2, 1)
        has_cov = ~np.isnan(rec["cov"][:, 0])
        col = {k: rec[k].tolist() for k in (
            "condition", "residual", "n_valid", "iterations", "flags", "n_constraints",
            "sigma_n", "translation_evidence", "model", "T_sigma_deg", "sigma_px", "kappa",
            "pixel_check", "n_alternatives")}
        # Each Motion's fields set straight into its __dict__ (all of them, the
        # defaults first): the values already have the types __init__ would
        # give, and its 25 keyword arguments were 2/3 of this conversion.
        out_list = []
        new = object.__new__
        for i in range(n):
            alts = cls._alternatives(out[i], method) if col["n_alternatives"][i] > 0 else ()
            # option covariance=False: not computed (NaN in fm_motion) -> None
            c = bool(has_cov[i])
            m = new(cls)
            d = m.__dict__
            d.update(_MOTION_DEFAULTS)
            d.update(
                T=T[i], omega=omega[i], eigenvalues=evals[i], eigenvectors=evecs[i],
                condition=col["condition"][i], residual=col["residual"][i],
                n_valid=col["n_valid"][i], method=method, iterations=col["iterations"][i],
                flags=col["flags"][i], n_constraints=col["n_constraints"][i],
                sigma_n=col["sigma_n"][i],
                translation_evidence=col["translation_evidence"][i],
                model=_MODEL_NAMES.get(col["model"][i]) or _model_name(col["model"][i]),
                cov=cov[i] if c else None, tangent=tangent[i] if c else None,
                T_sigma_deg=col["T_sigma_deg"][i], sigma_px=col["sigma_px"][i],
                kappa=col["kappa"][i], pixel_check=col["pixel_check"][i],
                alternatives=alts)
            out_list.append(m)
        return out_list

    @classmethod
    def _alternatives(cls, m, method):
        alts = []
        for i in range(min(int(m.n_alternatives), int(lib.FM_MAX_ALTERNATIVES))):
            a = m.alternatives[i]
            alts.append(cls(
                T=_vec(a.T, 3), omega=_vec(a.omega, 3), eigenvalues=np.zeros(3),
                eigenvectors=np.zeros((3, 3)), condition=0.0, residual=float(a.residual),
                n_valid=int(m.n_valid), method=method, model=_model_name(a.model),
                cov=_vec(a.cov, 25).reshape(5, 5), tangent=_vec(a.tangent, 6).reshape(2, 3).T,
                T_sigma_deg=math.degrees(math.sqrt(max(a.cov[0] + a.cov[6], 0.0))),
                sigma_px=float(m.sigma_px), kappa=float(m.kappa), delta=float(a.delta),
                flags=(lib.FM_FLAG_HAS_T if a.model in (lib.FM_MODEL_TRANSLATION,
                                                        lib.FM_MODEL_GENERAL) else 0) |
                (lib.FM_FLAG_HAS_OMEGA if a.model in (lib.FM_MODEL_ROTATION,
                                                      lib.FM_MODEL_GENERAL) else 0)))
        return tuple(alts)

    def _to_c(self):
        T = _vector3("motion.T", self.T)
        w = _vector3("motion.omega", self.omega)
        flags = self.flags
        if isinstance(flags, bool) or not isinstance(flags, (int, np.integer)) or \
                not 0 <= flags < 2 ** 32:
            raise errors.InvalidArgumentError(
                f"motion.flags must be an integer in [0, 2^32), got {flags!r}", code=2)
        m = ffi.new("fm_motion *")
        for i in range(3):
            m.T[i] = T[i]
            m.omega[i] = w[i]
        m.flags = int(flags)
        return m


def _model_name(model) -> str:
    name = lib.fm_model_name(model)
    return "unknown" if name == ffi.NULL else ffi.string(name).decode()


_MODEL_NAMES = {int(getattr(lib, n)): _model_name(getattr(lib, n)) for n in
                ("FM_MODEL_NONE", "FM_MODEL_ROTATION", "FM_MODEL_TRANSLATION", "FM_MODEL_GENERAL")}


def _motion_dtype():
    """fm_motion's fields that a Motion takes, as a numpy record type at the
    offsets cffi gives (the rest of the struct is skipped)."""
    fields = [("T", "f8", 3), ("omega", "f8", 3), ("eigenvalues", "f8", 3),
              ("eigenvectors", "f8", 9), ("condition", "f8", 0), ("residual", "f8", 0),
              ("n_valid", "i8", 0), ("n_constraints", "i8", 0), ("sigma_n", "f8", 0),
              ("translation_evidence", "f8", 0), ("iterations", "i4", 0),
              ("model", f"i{ffi.sizeof('fm_model')}", 0), ("cov", "f8", 25),
              ("tangent", "f8", 6), ("T_sigma_deg", "f8", 0), ("sigma_px", "f8", 0),
              ("kappa", "f8", 0), ("pixel_check", "f8", 0), ("n_alternatives", "i4", 0),
              ("flags", "u4", 0)]
    return np.dtype({
        "names": [f[0] for f in fields],
        "formats": [np.dtype((f[1], (f[2],))) if f[2] else np.dtype(f[1]) for f in fields],
        "offsets": [ffi.offsetof("fm_motion", f[0]) for f in fields],
        "itemsize": ffi.sizeof("fm_motion")}).newbyteorder("=")


_MOTION_DTYPE = _motion_dtype()
# every field of Motion with a default (the others are always given)
_MOTION_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Motion)
                    if f.default is not dataclasses.MISSING}
_MOTION_SIZE = ffi.sizeof("fm_motion")


def _vector3(name, value):
    """Three real numbers as a float64 array of shape (3,)."""
    try:
        arr = np.asarray(value)
    except Exception:
        arr = None
    if arr is None or arr.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be 3 real numbers, got {value!r}")
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    return arr.astype(np.float64)


def _c_method_ids() -> dict:
    out, ids = ffi.new("fm_method *"), {}
    for name in METHODS:  # a pure C function: no OpenCL, safe at import
        if lib.fm_method_from_name(name.encode(), out) == lib.FM_OK:
            ids[name] = int(out[0])
    return ids


_METHOD_IDS = _c_method_ids()


def _method_id(method: str) -> int:
    """The C id of a method name, checked here: a name with an embedded NUL
    reached C as its prefix and was accepted."""
    if not isinstance(method, str):
        raise TypeError(f"method must be a string, one of {', '.join(METHODS)}; got {method!r}")
    mid = _METHOD_IDS.get(method)
    if mid is None:
        raise errors.UnknownMethodError(
            f"unknown method {method!r}; expected one of {', '.join(METHODS)}", code=12)
    return mid


def _robust_id(robust) -> int:
    if robust is None:
        return 0
    if not isinstance(robust, str):
        raise TypeError(f"robust must be None or one of {sorted(ROBUST_LOSSES)}, "
                        f"got {robust!r}")
    if robust not in ROBUST_LOSSES:
        raise ValueError(f"robust must be None or one of {sorted(ROBUST_LOSSES)}, "
                         f"got {robust!r}")
    return ROBUST_LOSSES[robust]


def _layout(layout, order, many=False):
    """(planar, swapped) of a checked ``layout`` and ``order``: planar for
    (2, H, W) fields, swapped for (v, u). ``many``: estimate_many, which
    also takes the batched spellings "nhw2" / "n2hw"."""
    names = ("nhw2", "n2hw", "hw2", "2hw") if many else LAYOUTS
    if not isinstance(layout, str):
        raise TypeError(f"layout must be one of {', '.join(map(repr, names))}, got {layout!r}")
    if layout not in names:
        hint = ""
        if not many and layout in ("nhw2", "n2hw"):
            hint = (f"; {layout!r} (a batch of fields) is for estimate_many, one field is "
                    f"{layout[1:]!r}")
        raise ValueError(f"layout must be one of {', '.join(map(repr, names))} "
                         f"(hw2 = (height, width, 2), 2hw = (2, height, width)), got "
                         f"{layout!r}{hint}")
    if not isinstance(order, str):
        raise TypeError(f"order must be 'uv' or 'vu', got {order!r}")
    if order not in ORDERS:
        raise ValueError(f"order must be 'uv' (u = horizontal first) or 'vu' (v first, as "
                         f"scikit-image's optical_flow_tvl1 returns it), got {order!r}")
    return layout.lstrip("n") == "2hw", order == "vu"


def _field_stride(block, nf):
    """The distance in floats between the fields of an (n, H, W, 2) array
    that C can read in place (each field C-contiguous native float32, the
    fields in order at a fixed stride of at least one field), else None."""
    if block.dtype != np.float32 or not block.dtype.isnative or not block.flags.aligned:
        return None
    if block.shape[0] <= 1:
        return nf if block.shape[0] == 0 or block[0].flags.c_contiguous else None
    step = block.strides[0]
    if not block[0].flags.c_contiguous or step % 4 or step < 4 * nf:
        return None
    return step // 4


def _float_ptr(block):
    """The address of block's first float, for a call that reads it while
    ``block`` is referenced (a strided array has no contiguous buffer for
    ffi.from_buffer)."""
    if block.flags.c_contiguous:
        return ffi.cast("const float *", ffi.from_buffer(block))
    return ffi.cast("const float *", block.ctypes.data)


def _renumber(exc, start):
    """C numbers the fields of one batch call from 0: say the position in
    the whole input instead ("field 3 of the batch" of a call that started
    at field 64 is field 67)."""
    if start and exc.args and isinstance(exc.args[0], str):
        text = exc.args[0]
        found = re.match(r"field (\d+) of the batch", text)
        if found:
            exc.args = (f"field {start + int(found.group(1))} of the batch"
                        + text[found.end():],) + exc.args[1:]


def _layout_name(planar, many=False):
    return ("n" if many else "") + ("2hw" if planar else "hw2")


def _float_array(value, name, shape_words):
    """``value`` as a numpy array of a floating dtype (no copy of an array)."""
    if not isinstance(value, np.ndarray):
        try:
            value = np.asarray(value)
        except Exception as exc:  # pragma: no cover - numpy's own message
            raise TypeError(f"{name} must be an array of shape {shape_words}: {exc}") from None
    if value.dtype.kind != "f":
        raise TypeError(f"{name} must be a floating-point array (float32, or float64 which "
                        f"is converted), got dtype {value.dtype}")
    return value


def _c_order_view(arr, planar, swap):
    """A view of a field (or batch: leading axes kept) in the C library's
    order, (..., H, W, 2) with u first; no data is copied here."""
    if planar:
        arr = np.moveaxis(arr, -3, -1)
    if swap:
        arr = arr[..., ::-1]
    return arr


def _shape_error(name, got, height, width, planar, many=False):
    """The ValueError for a field (``many``: a batch) of the wrong shape,
    naming the layout expected and, if the array has the other layout's
    shape, the layout argument that reads it."""
    lead, lead_words = ((("N",), "N, ") if many else ((), ""))
    want = lead + ((2, height, width) if planar else (height, width, 2))
    words = f"({lead_words}2, height, width)" if planar else f"({lead_words}height, width, 2)"
    want_s = "(" + ", ".join(str(v) for v in want) + ")"
    msg = (f"{name} must have shape {words} = {want_s} for layout "
           f"{_layout_name(planar, many)!r}, got {tuple(got)}")
    other = (height, width, 2) if planar else (2, height, width)
    if tuple(got[len(lead):]) == other and len(got) == len(want):
        other_words = f"({lead_words}H, W, 2)" if planar else f"({lead_words}2, H, W)"
        msg += f"; {other_words} arrays take layout={_layout_name(not planar, many)!r}"
    return ValueError(msg)


def list_devices() -> list[str]:
    """The OpenCL devices found, one line each ("index: platform / device [type]")."""
    _use_opencl()
    buf = ffi.new("char[]", 8192)
    _check(lib.fm_list_devices(buf, len(buf)))
    return [line for line in ffi.string(buf).decode().splitlines() if line]


class Context:
    """An OpenCL device with the library's kernels compiled, created once and
    shared by plans. ``device``: index or name substring; None means the
    FLOWMOTION_DEVICE environment variable, else the first CPU device.

    Plans hold a reference to their context (it lives while they do); the
    context knows its plans only weakly, so that close() can close them.
    Not copyable or picklable: create one per process."""

    _ptr = None

    def __init__(self, device: str | int | None = None):
        if device is None:
            spec = ffi.NULL
        elif isinstance(device, bool) or not isinstance(device, (str, int, np.integer)):
            raise TypeError(f"device must be None, an index or a name, got {device!r}")
        else:
            text = str(int(device)) if not isinstance(device, str) else device
            if "\0" in text:
                raise errors.InvalidArgumentError(
                    f"device name {device!r} contains a NUL character", code=2)
            try:
                spec = text.encode("utf-8")
            except UnicodeEncodeError:
                raise errors.InvalidArgumentError(
                    f"device name {device!r} is not valid text", code=2) from None
        self._lock = threading.Lock()     # held by close() and by plan creation
        self._plans = weakref.WeakSet()  # plans made from this context, weakly
        _use_opencl()
        out = ffi.new("fm_context **")
        _check(lib.fm_context_create(spec, out))
        self._ptr = ffi.gc(out[0], _destructor(lib.fm_context_destroy))

    @property
    def device_name(self) -> str:
        _check_fork()
        with self._lock:
            return ffi.string(lib.fm_context_device_name(self._live())).decode()

    def _live(self):
        _check_fork()
        if self._ptr is None:
            raise ValueError("this Context is closed")
        return self._ptr

    def plan(self, width: int, height: int, camera: Camera, **options) -> "Plan":
        """A plan for fields of ``width`` x ``height`` pixels (see Plan)."""
        return Plan(self, width, height, camera, **options)

    def close(self):
        """Release the context now (idempotent). Its live plans are closed
        first (each waits for a call in flight); a closed context refuses new
        plans."""
        if _forked:  # the parent's lock may be held for ever; no C call here
            self._release_plans_and_self()
            return
        with self._lock:
            self._release_plans_and_self()

    def _release_plans_and_self(self):
        if self._ptr is None:
            return
        for plan in list(self._plans):
            plan.close()
        ptr, self._ptr = self._ptr, None
        ffi.release(ptr)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __copy__(self):
        raise _no_copy("Context", "copy", "share the one Context instead")

    def __deepcopy__(self, memo):
        raise _no_copy("Context", "copy", "share the one Context instead")

    def __reduce_ex__(self, protocol):
        raise _no_copy("Context", "pickle",
                       "create a Context in the process that uses it")

    def __repr__(self):
        if self._ptr is None:
            return "<flowmotion.Context closed>"
        if _forked:
            return "<flowmotion.Context of the parent process (unusable after fork)>"
        try:
            return f"<flowmotion.Context {self.device_name!r}>"
        except ValueError:  # closed by another thread meanwhile
            return "<flowmotion.Context closed>"


_INT32_MAX = 2 ** 31 - 1


def _as_int(name, value, minimum=None, maximum=_INT32_MAX):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise errors.InvalidArgumentError(f"{name} must be at least {minimum}, got {value}",
                                          code=2)
    if value > maximum:
        raise errors.InvalidArgumentError(f"{name} must be at most {maximum}, got {value}",
                                          code=2)
    return value


def _field_size(width, height, minimum, frames=False):
    """Checked (width, height) of a plan: integers >= minimum, at most 2^31
    pixels (the C library's limits, checked here so that the message names
    the field and no int32 conversion overflows). ``frames``: word the
    minimum as Horn-Schunck's frames."""
    if frames:
        width, height = _as_int("width", width), _as_int("height", height)
        if width < minimum or height < minimum:
            raise errors.InvalidArgumentError(
                f"frames must be at least {minimum} x {minimum} pixels, got width={width} "
                f"height={height}", code=2)
    else:
        width = _as_int("width", width, minimum)
        height = _as_int("height", height, minimum)
    if width * height > 2 ** 31:
        raise errors.InvalidArgumentError(
            f"a field of {width} x {height} pixels exceeds the 2^31-pixel limit", code=2)
    return width, height


class _ContextChild:
    """A C handle made from a Context (a Plan, a FlowPlan): registered in
    the context's weak set so that Context.close() closes it first; every C
    call and close() hold its lock (close() waits for a call in flight);
    close() is idempotent; usable as a context manager; not copyable."""

    _ptr = None
    _KIND = "Plan"
    _INSTEAD = "make another with ctx.plan(width, height, camera, **options)"

    def _attach(self, context, create, destroy):
        """Create the C handle (``create(c_context) -> pointer``) under the
        context's lock, so that a concurrent Context.close() either comes
        first (ValueError) or closes this handle too."""
        _check_fork()
        # reentrant: a KeyboardInterrupt can land between the lock's acquire
        # and the with-block that releases it (CPython handles signals right
        # after a call returns), leaving it held by this thread; a plain Lock
        # then made the next call on the plan after Ctrl-C hang for ever
        # (test_hardening's SIGINT test, about 1 run in 30 under load). Other
        # threads still wait for a call in flight, as close() must.
        self._lock = threading.RLock()
        with context._lock:
            cptr = context._live()
            raw = create(cptr)
            self._ptr = ffi.gc(raw, _destructor(destroy, keep=cptr))
            self._context = context  # strong: the context outlives its plans
            context._plans.add(self)

    @contextlib.contextmanager
    def _using(self):
        """The live C handle, locked for the duration of one C call."""
        _check_fork()  # before the lock: a parent's thread may have held it at fork
        with self._lock:
            if self._ptr is None:
                raise ValueError(f"this {self._KIND} is closed")
            yield self._ptr

    def _live(self):
        _check_fork()
        if self._ptr is None:
            raise ValueError(f"this {self._KIND} is closed")
        return self._ptr

    def close(self):
        """Release the handle's device buffers now (idempotent); waits for a
        call in flight on another thread."""
        if self._ptr is None:
            return
        if _forked:  # no C call and no lock in a forked child (see _check_fork)
            ptr, self._ptr = self._ptr, None
            ffi.release(ptr)
            return
        with self._lock:
            ptr, self._ptr = self._ptr, None
            if ptr is not None:
                ffi.release(ptr)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __copy__(self):
        raise _no_copy(self._KIND, "copy", self._INSTEAD)

    def __deepcopy__(self, memo):
        raise _no_copy(self._KIND, "copy", self._INSTEAD)

    def __reduce_ex__(self, protocol):
        raise _no_copy(self._KIND, "pickle", self._INSTEAD + " in the process that uses it")


def _plan_options(options: dict) -> dict:
    """Plan options checked and converted (None = the default, dropped):
    name -> int or float, in the range of its C field."""
    unknown = sorted(set(options) - set(Plan._OPTIONS))
    if unknown:
        raise TypeError(f"unknown plan option(s) {unknown}; known: {list(Plan._OPTIONS)}")
    checked = {}
    for name, value in options.items():
        kind = Plan._OPTIONS[name][0]
        if value is None:
            continue
        if kind is float:
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise TypeError(f"option {name} must be a number, got {value!r}")
            value = _real(f"option {name}", value)
        elif kind is bool:
            if not isinstance(value, (bool, np.bool_, int, np.integer)) or value not in (0, 1):
                raise TypeError(f"option {name} must be True or False, got {value!r}")
            value = int(bool(value))
        else:
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise TypeError(f"option {name} must be an integer, got {value!r}")
            value = int(value)
            if name == "seed":
                if not 0 <= value < 2 ** 64:
                    raise errors.InvalidArgumentError(
                        f"option seed must be in [0, 2^64), got {value}", code=2)
            elif not -2 ** 31 <= value < 2 ** 31:
                raise errors.InvalidArgumentError(
                    f"option {name} must be in [-2^31, 2^31), got {value}", code=2)
        checked[name] = value
    return checked


class Plan(_ContextChild):
    """Fixed width, height, camera and options, with device buffers allocated
    once. ``estimate``, ``depth`` and ``moments`` then run on any flow array of
    shape (height, width, 2). Calls from several threads are serialised (a
    lock, which close() takes too: it waits for a call in flight). Not
    copyable or picklable (it owns device buffers)."""

    undistortion = None  # flowmotion.distortion.Undistortion of a camera with distortion

    # option name -> (type, description); see fm_options in flowmotion.h
    _OPTIONS = {
        "spacing": (int, "subspace: grid spacing S of the constraint centres (default 8)"),
        "mask_size": (int, "subspace: odd k of the k x k mask (default 7)"),
        "separable": (bool, "subspace: separable mask c_x c_y^T (default False)"),
        "sigma_n": (float, "flow noise std in pixels for unbiased/dithered (default: estimate)"),
        "seed": (int, "subspace-dithered: seed of the dithering noise (default 0)"),
        "max_iterations": (int, "iterative methods: iteration limit (default 100)"),
        "pixel_check": (bool, "subspace: compare with the pixel-level ML_2 fit (default True)"),
        "covariance": (bool, "every estimate's covariance (default True; False: faster, "
                             "Motion.cov, T_sigma_deg, sigma_px and kappa NaN)"),
    }

    def __init__(self, context: Context, width: int, height: int, camera: Camera, **options):
        if not isinstance(context, Context):
            raise TypeError(f"context must be a flowmotion.Context, got {context!r}")
        self.width, self.height = _field_size(width, height, 3)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
        self.camera = camera
        checked = _plan_options(options)
        self.options = dict(options)
        opts = ffi.new("fm_options *")
        lib.fm_options_init(opts)
        for name, value in checked.items():
            setattr(opts, name, value)
        cam = camera._c()
        # lens distortion: the pinhole resampling map, built once per
        # (camera, size) and shared (flowmotion.distortion)
        undistortion = None
        if camera.dist:
            undistortion = _distortion.undistortion(camera, self.width, self.height)
            if undistortion.n_valid == 0:
                raise errors.InvalidArgumentError(
                    f"the distortion of {camera} leaves no pixel of a {self.width} x "
                    f"{self.height} image with a pinhole equivalent inside the image (the "
                    f"distorted positions of every pinhole pixel fall outside it or beyond "
                    f"the radius where the model folds back): check the coefficients and "
                    f"that K is for this image size", code=2)

        def create(cptr):
            out = ffi.new("fm_plan **")
            _check(lib.fm_plan_create(cptr, self.width, self.height, cam, opts, out))
            return out[0]

        self._attach(context, create, lib.fm_plan_destroy)
        self.undistortion = undistortion

    def _pinhole(self, flow, mask):
        """(flow, mask) for the C call: a distorted camera's field resampled
        onto the pinhole grid, its mask folded into the flow (NaN)."""
        if self.undistortion is None:
            return flow, mask
        return self.undistortion.flow(flow, mask), None

    # -- input checking ---------------------------------------------------
    def _flow(self, flow, planar=False, swap=False):
        """One field checked against the plan and the layout, as C-contiguous
        float32 (H, W, 2) u, v: the array itself when it is that already,
        else one converting copy (also of a misaligned array, as a message
        buffer of Dask can give)."""
        return np.require(self._field_view(flow, planar, swap), np.float32, "CA")

    def _field_view(self, flow, planar, swap, name="flow"):
        """One field checked, as a view in the C order (no copy)."""
        words = "(2, height, width)" if planar else "(height, width, 2)"
        flow = _float_array(flow, name, words)
        want = (2, self.height, self.width) if planar else (self.height, self.width, 2)
        if flow.shape != want:
            raise _shape_error(name, flow.shape, self.height, self.width, planar)
        return _c_order_view(flow, planar, swap)

    def _mask(self, mask):
        if mask is None:
            return None
        mask = np.asarray(mask)
        if mask.shape != (self.height, self.width):
            raise ValueError(f"mask must have shape ({self.height}, {self.width}), got "
                             f"{mask.shape}")
        if mask.dtype == np.bool_:
            mask = mask.view(np.uint8)
        elif mask.dtype.kind in "iu":
            mask = mask != 0
        elif mask.dtype.kind == "f":
            raise TypeError("mask must be boolean or integer (non-zero = use the pixel), "
                            f"got {mask.dtype}")
        else:
            raise TypeError(f"mask must be boolean or uint8, got {mask.dtype}")
        return np.ascontiguousarray(mask, dtype=np.uint8)

    @staticmethod
    def _ptrs(flow, mask):
        fp = ffi.cast("const float *", ffi.from_buffer(flow))
        mp = ffi.NULL if mask is None else ffi.cast("const uint8_t *", ffi.from_buffer(mask))
        return fp, mp

    # -- execution --------------------------------------------------------
    def estimate(self, flow, method: str = DEFAULT_METHOD, mask=None,
                 robust: "str | None" = None, *, layout: str = "hw2",
                 order: str = "uv") -> Motion:
        """Estimate the motion from one flow field in pixels/frame:
        (H, W, 2) with ``layout="hw2"`` (the default), (2, H, W) with
        ``layout="2hw"``; ``order="vu"`` for v (down) before u (right), as
        scikit-image's optical_flow_tvl1 returns it.

        method: "auto" (the default) chooses the model (``Motion.model``:
        "none", "rotation", "translation" or "general") robustly and lists the
        other solutions that fit about as well in ``Motion.alternatives``
        (``Motion.ambiguous`` when the data cannot tell them apart); it is
        robust by construction (robust None or "tukey") and returns
        ``weights``. The fixed methods of the papers are in METHODS.

        robust: None, or "cauchy" / "huber" / "tukey" for every fixed method:
        a least-median start over tiles, then iteratively reweighted least
        squares in the method's model (Cauchy and Huber after a Tukey pass);
        the result's ``weights`` holds each pixel's weight."""
        mid = _method_id(method)
        loss = _robust_id(robust)
        if method == "auto":
            bad = _auto_robust_message(method, robust)
            if bad:
                raise ValueError(bad)
            loss = ROBUST_LOSSES["tukey"]
        planar, swap = _layout(layout, order)
        flow = self._flow(flow, planar, swap)
        mask = self._mask(mask)
        flow, mask = self._pinhole(flow, mask)
        out = ffi.new("fm_motion *")
        weights = None
        with self._using() as ptr:
            fp, mp = self._ptrs(flow, mask)
            if loss == 0:
                _check(lib.fm_plan_estimate(ptr, mid, fp, mp, out))
            else:
                weights = np.empty((self.height, self.width), np.float32)
                _check(lib.fm_plan_estimate_robust(
                    ptr, mid, fp, mp, loss, out, ffi.cast("float *", ffi.from_buffer(weights))))
        motion = Motion._from_c(out, method)
        if weights is not None:
            motion = dataclasses.replace(motion, weights=weights)
        return motion

    def estimate_many(self, flows, method: str = DEFAULT_METHOD, masks=None,
                      chunk: int = 64, *, mask=None, robust: "str | None" = None,
                      layout: str = "nhw2", order: str = "uv") -> list:
        """Estimate every field of an (N, H, W, 2) array, or of an iterable of
        (H, W, 2) fields (taken `chunk` at a time), in batched C calls.
        ``layout="n2hw"``: an (N, 2, H, W) array or (2, H, W) fields ("hw2" /
        "2hw" are accepted as the same); ``order`` as in :meth:`estimate`.
        masks: None, an (N, H, W) array, or an iterable matching `flows`;
        mask: one (H, W) mask for every field (not both). robust: as in
        :meth:`estimate`, one robust solve per field, each Motion keeping
        its ``weights``. A C-contiguous float32 (N, H, W, 2) array, or one
        whose fields are each C-contiguous (a slice ``flows[::2]``), goes to
        C in one call without a copy; other arrays are converted `chunk`
        fields at a time.
        Returns a list of Motion in input order. If a field fails, or the
        iterator raises at item k, the exception carries ``.index`` (the
        failing field: k) and ``.completed`` (the Motions of every field
        before it, none dropped); so does any other exception (a bad
        argument: index 0)."""
        if self.undistortion is not None:
            return self._estimate_many_distorted(flows, method, masks, chunk, mask, robust,
                                                 layout, order)
        return self._estimate_many_c(flows, method, masks, chunk, mask, robust, layout, order)

    def _estimate_many_c(self, flows, method, masks, chunk, mask, robust, layout, order):
        """estimate_many on fields already in the pinhole model."""
        results = []
        positioned = pending = failure = None
        try:
            mid = _method_id(method)
            loss = _robust_id(robust)
            if isinstance(chunk, (bool, np.bool_)) or \
                    not isinstance(chunk, (int, np.integer)) or chunk < 1:
                raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
            chunk = int(chunk)
            planar, swap = _layout(layout, order, many=True)
            if mask is not None and masks is not None:
                raise ValueError("give mask= (one (height, width) mask for every field) or "
                                 "masks= (one per field), not both")
            bad = _auto_robust_message(method, robust)
            if bad:
                raise errors.InvalidArgumentError(bad, code=2)
            one = self._mask(mask)
            nf = self.height * self.width * 2
            if isinstance(flows, np.ndarray):
                src = self._batch_view(flows, planar, swap)
                msrc = None if masks is None else self._mask_block(masks, src.shape[0])
                total = src.shape[0]
                # one C call on the caller's memory when it is in the C layout
                direct = one is None and not loss and _field_stride(src, nf) is not None
                it = mit = None
            else:
                it = iter(flows)
                mit = None if masks is None else iter(masks)
            pos = 0
            mrep = None  # `one` repeated for a batch call (C takes a mask per field)
            while True:
                if it is None:
                    if direct:
                        block, mblock = src, msrc
                    else:
                        block = np.require(src[pos:pos + chunk], np.float32, "CA")
                        mblock = None if msrc is None else msrc[pos:pos + chunk]
                else:
                    # the fields the iterator gives before a failure at item k
                    # are estimated first, then the failure is raised: .index k
                    fs, mk, pending = self._take(it, mit, chunk, len(results), planar, swap)
                    if not fs:
                        if pending is not None:
                            raise pending
                        break
                    block = np.empty((len(fs), self.height, self.width, 2), np.float32)
                    for k, f in enumerate(fs):
                        block[k] = f  # the one copy (and conversion) of each field
                    mblock = None if mit is None else self._stack_masks(mk)
                    fs = mk = None
                n = block.shape[0]
                stride = _field_stride(block, nf)
                if one is not None and not loss:
                    if mrep is None or mrep.shape[0] < n:
                        mrep = np.ascontiguousarray(np.broadcast_to(one, (n,) + one.shape))
                    mblock = mrep[:n]
                start = len(results)
                with self._using() as ptr:
                    fp = _float_ptr(block)
                    if loss:
                        # one robust solve per field ([fm_plan_estimate_robust]);
                        # each result is kept as soon as it exists
                        for i in range(n):
                            mi = one if mblock is None else mblock[i]
                            weights = np.empty((self.height, self.width), np.float32)
                            out = ffi.new("fm_motion *")
                            status = lib.fm_plan_estimate_robust(
                                ptr, mid, fp + i * stride,
                                ffi.NULL if mi is None else
                                ffi.cast("const uint8_t *", ffi.from_buffer(mi)),
                                loss, out, ffi.cast("float *", ffi.from_buffer(weights)))
                            try:
                                _check(status)
                            except Exception as exc:
                                exc.args = (f"field {start + i} of the batch: "
                                            f"{exc.args[0] if exc.args else ''}",) + exc.args[1:]
                                positioned = failure = exc
                                break
                            results.append(dataclasses.replace(
                                Motion._from_c(out, method), weights=weights))
                    elif n:
                        out = ffi.new("fm_motion[]", n)
                        done = ffi.new("size_t *")
                        mp = (ffi.NULL if mblock is None
                              else ffi.cast("const uint8_t *", ffi.from_buffer(mblock)))
                        status = lib.fm_plan_estimate_batch(ptr, mid, fp, n, stride, mp, 0, out,
                                                            done)
                        try:
                            _check(status)  # under the lock: fm_last_error is this call's
                        except Exception as exc:
                            _renumber(exc, start)
                            positioned = failure = exc
                        results.extend(Motion._from_c_many(out, int(done[0]), method))
                if failure is not None:
                    failure.index = len(results)
                    failure.completed = list(results)
                    raise failure
                if pending is not None:
                    raise pending
                pos += n
                if it is None:
                    if direct or pos >= total:
                        break
                elif n < chunk:
                    break
        except BaseException as exc:
            # Anything else that stops the batch - a bad argument (index 0),
            # Ctrl-C (KeyboardInterrupt, raised when the C call of a chunk
            # returns or while the iterator runs), a bad field or an exception
            # of the iterator (raised after the fields before it) - says where
            # it stopped like a C failure: .completed are the results kept and
            # .index == len(.completed) the field that failed (issues 7, 10).
            if exc is not positioned:
                try:
                    exc.index = len(results)
                    exc.completed = list(results)
                except AttributeError:  # pragma: no cover - an exception with __slots__
                    pass
            raise
        finally:
            # no cycle exception -> traceback -> this frame -> exception: the
            # plan (self, a local here) must not wait for the cycle collector
            positioned = pending = failure = None
        return results

    def _estimate_many_distorted(self, flows, method, masks, chunk, mask, robust, layout,
                                 order):
        """estimate_many for a camera with distortion: each field (and its
        mask) is checked, resampled onto the pinhole grid as it is taken,
        and the pinhole fields go through the iterator path (same .index /
        .completed on failure)."""
        try:
            planar, swap = _layout(layout, order, many=True)
            if mask is not None and masks is not None:
                raise ValueError("give mask= (one (height, width) mask for every field) or "
                                 "masks= (one per field), not both")
            one = self._mask(mask)
            if isinstance(flows, np.ndarray):
                src = self._batch_view(flows, planar, swap)
                fields = (src[i] for i in range(src.shape[0]))
                if masks is not None:
                    masks = self._mask_block(masks, src.shape[0])
            else:
                fields = (self._field_view(f, planar, swap) for f in flows)
            mit = None if masks is None else iter(masks)
        except BaseException as exc:
            try:
                exc.index, exc.completed = 0, []
            except AttributeError:  # pragma: no cover
                pass
            raise

        def pinhole():
            for k, f in enumerate(fields):
                m = one
                if mit is not None:
                    try:
                        m = self._mask(next(mit))
                    except StopIteration:
                        raise ValueError(f"masks has fewer entries than flows: no mask for "
                                         f"field {k}") from None
                yield self.undistortion.flow(f, m)

        return self._estimate_many_c(pinhole(), method, None, chunk, None, robust, "nhw2", "uv")

    def _take(self, it, mit, chunk, position, planar=False, swap=False):
        """Up to ``chunk`` checked fields (views in the C order, not yet
        copied) and masks from the iterators, and the exception that stopped
        them early (the iterator's own, or a refused field or mask, at item
        position + len(fields)), or None."""
        fs, mk, failure = [], [], None
        try:
            while len(fs) < chunk:
                try:
                    f = next(it)
                except StopIteration:
                    break
                f = self._field_view(f, planar, swap)
                if mit is not None:
                    try:
                        m = next(mit)
                    except StopIteration:
                        raise ValueError(f"masks has fewer entries than flows: no mask for "
                                         f"field {position + len(fs)}") from None
                    mk.append(self._mask(m))
                fs.append(f)
        except BaseException as exc:
            failure = exc
        try:
            return fs, mk, failure
        finally:
            failure = None  # this frame is in the exception's traceback: no cycle

    def _stack_masks(self, mk):
        """The (n, H, W) uint8 block of a chunk's checked masks, a None (every
        pixel) as ones; None when every mask of the chunk is None. (np.stack
        of Nones made an object array whose pointers C read as mask bytes.)"""
        if all(m is None for m in mk):
            return None
        full = np.ones((self.height, self.width), np.uint8)
        return np.ascontiguousarray(np.stack([full if m is None else m for m in mk]))

    def _batch_view(self, flows, planar, swap):
        """An (N, ...) array checked against the plan and the layout, as a
        view (N, H, W, 2) in the C order (no copy)."""
        if flows.dtype.kind != "f":
            raise TypeError(f"flows must be floating-point (float32 preferred), got {flows.dtype}")
        want = (2, self.height, self.width) if planar else (self.height, self.width, 2)
        if flows.ndim != 4 or flows.shape[1:] != want:
            raise _shape_error("flows", flows.shape, self.height, self.width, planar, many=True)
        return _c_order_view(flows, planar, swap)

    def _mask_block(self, masks, n):
        masks = np.asarray(masks)
        if masks.shape != (n, self.height, self.width):
            raise ValueError(f"masks must have shape ({n}, {self.height}, {self.width}), got "
                             f"{masks.shape}")
        if masks.dtype.kind not in "biu":
            raise TypeError(f"masks must be boolean or integer, got {masks.dtype}")
        if masks.dtype == np.bool_ and masks.flags.c_contiguous:
            return masks.view(np.uint8)  # numpy's bools are the bytes 0 and 1
        return np.ascontiguousarray(masks != 0, dtype=np.uint8)

    def depth(self, flow, motion: Motion, mask=None, *, layout: str = "hw2",
              order: str = "uv") -> np.ndarray:
        """Relative depth map (H, W) float32 for ``motion`` ([EB] eq. 15):
        in units of |T| per frame, NaN where undefined. ``layout``,
        ``order``: as in :meth:`estimate`."""
        if not isinstance(motion, Motion):
            raise TypeError(f"motion must be a flowmotion.Motion, got {type(motion).__name__}")
        planar, swap = _layout(layout, order)
        flow = self._flow(flow, planar, swap)
        mask = self._mask(mask)
        flow, mask = self._pinhole(flow, mask)
        m = motion._to_c()
        out = np.empty((self.height, self.width), dtype=np.float32)
        with self._using() as ptr:
            fp, mp = self._ptrs(flow, mask)
            _check(lib.fm_plan_depth(ptr, fp, mp, m, ffi.cast("float *", ffi.from_buffer(out))))
        return out

    def rotation_given(self, flow, T, mask=None, *, layout: str = "hw2",
                       order: str = "uv") -> Motion:
        """Omega for a given translation direction T by least squares
        ([EB] eq. 14); the result's residual is the mean squared flow
        residual after the best depth (eq. 15). ``layout``, ``order``: as
        in :meth:`estimate`."""
        T = _vector3("T", T)
        planar, swap = _layout(layout, order)
        flow = self._flow(flow, planar, swap)
        mask = self._mask(mask)
        flow, mask = self._pinhole(flow, mask)
        out = ffi.new("fm_motion *")
        t = ffi.new("double[3]", [float(v) for v in T])
        with self._using() as ptr:
            fp, mp = self._ptrs(flow, mask)
            _check(lib.fm_plan_rotation_given(ptr, fp, mp, t, out))
        return Motion._from_c(out, "rotation-given")

    def moments(self, flow, mask=None, *, layout: str = "hw2", order: str = "uv") -> dict:
        """The raw sums of one pass (see fm_moments in flowmotion.h).
        ``layout``, ``order``: as in :meth:`estimate`."""
        planar, swap = _layout(layout, order)
        flow = self._flow(flow, planar, swap)
        mask = self._mask(mask)
        flow, mask = self._pinhole(flow, mask)
        out = ffi.new("fm_moments *")
        with self._using() as ptr:
            fp, mp = self._ptrs(flow, mask)
            _check(lib.fm_plan_moments(ptr, fp, mp, out))
        return {
            "n_valid": int(out.n_valid),
            "G": _vec(out.G, 6),
            "geom": _vec(out.geom, 15),
            "flow_u": _vec(out.flow_u, 10),
            "flow_v": _vec(out.flow_v, 10),
        }

    def __repr__(self):
        state = "closed" if self._ptr is None else "open"
        return f"<flowmotion.Plan {self.width}x{self.height} {self.camera} {state}>"


_default = None
_default_lock = threading.Lock()
_plan_cache: "OrderedDict[tuple, Plan]" = OrderedDict()
_PLAN_CACHE_SIZE = 8


def default_context() -> Context:
    """The process-wide context used by :func:`estimate`, created on first use."""
    global _default
    _check_fork()
    with _default_lock:
        if _default is None or _default._ptr is None:
            _default = Context()
        return _default


def _cached_plan(width, height, camera, options) -> Plan:
    """A plan of the default context from a small LRU cache. ``options``
    must be checked (_plan_options: hashable numbers). Eviction only drops
    the cache's reference: a thread still using the plan keeps it alive, and
    it is freed when the last user lets go (closing it here freed it under
    another thread's call)."""
    key = (width, height, camera, tuple(sorted(options.items())))
    with _default_lock:
        plan = _plan_cache.get(key)
        if plan is not None and plan._ptr is not None:
            _plan_cache.move_to_end(key)
            return plan
    plan = default_context().plan(width, height, camera, **options)
    with _default_lock:
        _plan_cache[key] = plan
        _plan_cache.move_to_end(key)
        while len(_plan_cache) > _PLAN_CACHE_SIZE:
            _plan_cache.popitem(last=False)
    return plan


def _field_shape_of(shape, planar, what):
    """(width, height) of a field of ``shape`` in the layout (checked: a
    field of at least 3 x 3 pixels)."""
    words = "(2, height, width)" if planar else "(height, width, 2)"
    if len(shape) != 3 or (shape[0] if planar else shape[2]) != 2:
        other = ("(height, width, 2) arrays take layout='hw2'" if planar
                 else "(2, height, width) arrays take layout='2hw'")
        raise ValueError(f"{what} must have shape {words} for layout "
                         f"{_layout_name(planar)!r}, got {tuple(shape)} ({other})")
    h, w = shape[1:] if planar else shape[:2]
    return _field_size(w, h, 3)


def estimate(flow, camera: Camera, method: str = DEFAULT_METHOD, mask=None,
             robust: "str | None" = None, *, layout: str = "hw2", order: str = "uv",
             **options) -> Motion:
    """Estimate the camera motion from one flow field with a cached plan on
    the default context. See Plan.estimate (``layout``, ``order``)."""
    _check_fork()
    planar, _ = _layout(layout, order)
    flow_arr = flow if isinstance(flow, np.ndarray) else np.asarray(flow)
    w, h = _field_shape_of(flow_arr.shape, planar, "flow")
    if flow_arr.dtype.kind != "f":
        raise TypeError(f"flow must be a floating-point array (float32, or float64 which "
                        f"is converted), got dtype {flow_arr.dtype}")
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
    checked = _plan_options(options)
    _method_id(method)
    _robust_id(robust)
    return _cached_plan(w, h, camera, checked).estimate(flow_arr, method=method, mask=mask,
                                                        robust=robust, layout=layout,
                                                        order=order)


def estimate_many(flows, camera: Camera, method: str = DEFAULT_METHOD, masks=None,
                  chunk: int = 64, *, mask=None, robust: "str | None" = None,
                  layout: str = "nhw2", order: str = "uv", **options) -> list:
    """Plan.estimate_many with a cached plan of the default context, its
    size taken from the array (or the first field of an iterable). The
    exceptions carry ``.index`` and ``.completed`` as there (a bad argument
    or a first field that gives no size: index 0)."""
    try:
        _check_fork()
        planar, _ = _layout(layout, order, many=True)
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
        checked = _plan_options(options)
        _method_id(method)
        _robust_id(robust)
        if isinstance(flows, np.ndarray):
            if flows.ndim != 4:
                raise _shape_error("flows", flows.shape, "height", "width", planar, many=True)
            w, h = _field_shape_of(flows.shape[1:], planar, "each field of flows")
        else:
            it = iter(flows)
            try:
                first = next(it)
            except StopIteration:
                return []
            shape = np.shape(first)
            w, h = _field_shape_of(shape, planar, "the first field")
            flows = itertools.chain([first], it)
            first = None
        plan = _cached_plan(w, h, camera, checked)
    except BaseException as exc:
        try:
            exc.index, exc.completed = 0, []
        except AttributeError:  # pragma: no cover - an exception with __slots__
            pass
        raise
    return plan.estimate_many(
        flows, method=method, masks=masks, chunk=chunk, mask=mask, robust=robust,
        layout=layout, order=order)
