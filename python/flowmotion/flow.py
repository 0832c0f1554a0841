"""Optical flow from two frames: coarse-to-fine Horn & Schunck on the
library's OpenCL context (kernels/hs.cl, libflowmotion/src/flow_hs.c).

Horn & Schunck, "Determining Optical Flow" (Artificial Intelligence 17,
1981; the flow both [BH] and [EB] cite): the flow minimising the
brightness-constancy error plus ``alpha**2`` times the flow gradient,
computed on a Gaussian pyramid coarse to fine, with frame1 warped by the
current flow before each linearisation, red-black SOR sweeps for the
equations of each warp and a 5 x 5 median filter of the flow after each warp
(Sun, Roth & Black, CVPR 2010). By default both terms use the Charbonnier
penalty (``data_eps``, ``smooth_eps``; 0 gives Horn & Schunck's squares) and
the pyramid is as deep as the frame size allows (``levels=None``: coarsest
level 8..14 pixels on its smaller side), so that displacements of a quarter
of the smaller side are followed. The flow is symmetric by default: the flow of
frame1 towards frame0 is computed too and averaged, negated, with the forward
flow where the forward flow leads (``symmetric``, see :func:`symmetric_flow`). Everything runs on the device: one upload
of the two frames and one download of the flow per call.

When the flow comes near what the pyramid can follow, ``FlowPlan.run`` (and
so ``horn_schunck``) warns with a :class:`FlowWarning` saying so (and
whether more levels would help); ``FlowPlan.last_report`` has the numbers (a
:class:`FlowReport`).

>>> flow = horn_schunck(frame0, frame1)          # (H, W, 2) float32
>>> with FlowPlan(ctx, W, H) as fp:              # reusable, buffers allocated once
...     flows = [fp.run(a, b) for a, b in zip(frames, frames[1:])]

The flow is that of frame0's pixels towards frame1 (frame0(x) ~ frame1(x +
flow(x))), u right and v down in pixels per frame: the library's convention,
ready for ``Plan.estimate``. Frames may have any intensity scale (both are
mapped to [0, 1] by their joint range, and ``alpha`` refers to that range);
uint8, integer and float64 frames are converted to float32.
"""
from __future__ import annotations

import os
import sys
import threading
import warnings
from collections import OrderedDict

import numpy as np

from . import errors
from ._core import (Context, _check, _check_fork, _ContextChild, _field_size, _real,
                    default_context)
from ._flowmotion_cffi import ffi, lib

__all__ = ["FlowPlan", "FlowReport", "FlowWarning", "horn_schunck", "symmetric_flow", "DEFAULTS",
           "REACH_PX"]

#: The defaults of fm_hs_options_init (levels None = automatic, C's 0), tuned
#: on Yosemite and scikit-image's stereo_motorcycle together (see the README).
DEFAULTS = {"alpha": 0.1, "levels": None, "iterations": 20, "warps": 4, "median": 5,
            "omega": 1.9, "alpha_level_factor": 0.7, "smooth_eps": 0.05, "data_eps": 0.02,
            "symmetric": True}

#: FM_HS_REACH_PX: the displacement, in pixels of the coarsest level, that the
#: pyramid is taken to follow; the reach is REACH_PX * 2**(levels - 1) pixels.
REACH_PX = 4.0

_FLAG_NAMES = (("near_reach", "FM_FLOW_NEAR_REACH"), ("few_levels", "FM_FLOW_FEW_LEVELS"))


class FlowWarning(UserWarning):
    """The Horn-Schunck flow may be wrong: the motion comes near what the
    pyramid follows (see ``FlowPlan.last_report``)."""


class FlowReport:
    """What one ``FlowPlan.run`` found (C: ``fm_flow_report``).

    ``levels`` in use and ``levels_auto`` (the automatic depth for the size);
    ``reach``: REACH_PX * 2**(levels - 1), the displacement in pixels the
    pyramid is taken to follow; ``max_flow``: the largest |flow|;
    ``near_fraction``: the share of pixels moving more than reach / 2;
    ``flags``: a frozenset of ``"near_reach"`` (over 1% of the pixels move
    more than reach / 2: the flow may have lost the motion, and a lost flow
    is still large there) and ``"few_levels"`` (levels given, fewer than
    levels_auto; informational). Frames that do not show one scene are not
    detected."""

    __slots__ = ("levels", "levels_auto", "reach", "max_flow", "near_fraction", "flags")

    def __init__(self, c):
        self.levels = int(c.levels)
        self.levels_auto = int(c.levels_auto)
        self.reach = float(c.reach)
        self.max_flow = float(c.max_flow)
        self.near_fraction = float(c.near_fraction)
        self.flags = frozenset(name for name, macro in _FLAG_NAMES
                               if c.flags & getattr(lib, macro))

    @property
    def suspect(self) -> bool:
        """Whether the flow may be wrong (near_reach)."""
        return "near_reach" in self.flags

    def message(self) -> str:
        """One sentence on what is suspect and what to do ('' if nothing)."""
        if not self.suspect:
            return ""
        text = (f"Horn-Schunck flow may be wrong: {100 * self.near_fraction:.1f}% of the pixels "
                f"move more than {self.reach / 2:.0f} px (up to {self.max_flow:.0f} px), near "
                f"the ~{self.reach:.0f} px that {self.levels} pyramid levels follow")
        if "few_levels" in self.flags:
            return text + (f"; levels={self.levels} was given, the automatic depth for this "
                           f"size is {self.levels_auto} (levels=None)")
        return text + ("; the pyramid is as deep as this frame size allows: the motion is "
                       "too large for the frames, or they do not show one scene")

    def __repr__(self):
        return (f"FlowReport(levels={self.levels}, levels_auto={self.levels_auto}, "
                f"reach={self.reach:g}, max_flow={self.max_flow:.3g}, "
                f"near_fraction={self.near_fraction:.3g}, flags={sorted(self.flags)})")


def _frame(name, frame):
    """A 2-D real frame as C-contiguous float32, every value finite."""
    if not isinstance(frame, np.ndarray):
        try:
            frame = np.asarray(frame)
        except Exception as exc:  # pragma: no cover - numpy's own message
            raise TypeError(f"{name} must be a 2-D array of grey values: {exc}") from None
    if frame.dtype.kind not in "uif":
        raise TypeError(f"{name} must be a real-valued grey image (uint8, integer or float), "
                        f"got dtype {frame.dtype}")
    if frame.ndim != 2:
        hint = " (convert colour images to grey first)" if frame.ndim == 3 else ""
        raise errors.InvalidArgumentError(
            f"{name} must be a 2-D (height, width) grey image, got shape {frame.shape}{hint}",
            code=2)
    with np.errstate(over="ignore", invalid="ignore"):  # reported just below
        out = np.ascontiguousarray(frame, dtype=np.float32)
    if not np.isfinite(out).all():
        r, c = np.argwhere(~np.isfinite(out))[0]
        raise errors.InvalidArgumentError(
            f"{name} must be finite, but pixel (row {r}, column {c}) is {frame[r, c]!r}"
            + (" (out of float32 range)" if np.isfinite(frame[r, c]) else ""), code=2)
    return out


def _caller_level() -> int:
    """The stacklevel that points a warning at the first frame outside this
    module (FlowPlan.run called directly, or through horn_schunck)."""
    here = sys._getframe(1).f_code.co_filename
    level, frame = 1, sys._getframe(1)
    while frame is not None and frame.f_code.co_filename == here:
        frame = frame.f_back
        level += 1
    return level


def _int_option(name, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    value = int(value)
    if not lo <= value <= hi:
        raise errors.InvalidArgumentError(f"{name} must be in {lo}..{hi}, got {value}", code=2)
    return value


def _float_option(name, value):
    try:
        return _real(name, value)
    except TypeError:
        raise TypeError(f"{name} must be a number, got {value!r}") from None


def _hs_options(alpha, levels, iterations, warps, median, omega, alpha_level_factor,
                smooth_eps, data_eps, symmetric=DEFAULTS["symmetric"]) -> dict:
    """The Horn-Schunck options checked in Python (types and the ranges of
    their C fields; the C library checks the rest): name -> int, float or
    None (levels: automatic)."""
    if levels is not None:
        if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)):
            raise TypeError(f"levels must be an integer, got {levels!r} (or None: the "
                            f"automatic depth)")
        if not 1 <= int(levels) <= 16:
            raise errors.InvalidArgumentError(
                f"levels must be in 1..16, got {int(levels)} (or None: the automatic depth)",
                code=2)
        levels = int(levels)
    if not isinstance(symmetric, (bool, np.bool_)):
        raise TypeError(f"symmetric must be True or False, got {symmetric!r}")
    return {"alpha": _float_option("alpha", alpha),
            "levels": levels,
            "iterations": _int_option("iterations", iterations, 1, 100000),
            "warps": _int_option("warps", warps, 1, 1000),
            "median": _int_option("median", median, 0, 5),
            "omega": _float_option("omega", omega),
            "alpha_level_factor": _float_option("alpha_level_factor", alpha_level_factor),
            "smooth_eps": _float_option("smooth_eps", smooth_eps),
            "data_eps": _float_option("data_eps", data_eps),
            "symmetric": bool(symmetric)}


def _bilinear(field, x, y):
    """``field`` (H, W, 2) sampled at the points (x, y) (pixels, inside
    [0, W - 1] x [0, H - 1]) by bilinear interpolation, in float64."""
    h, w = field.shape[:2]
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2)
    ax = (x - x0)[..., None]
    ay = (y - y0)[..., None]
    f = field.astype(np.float64, copy=False)
    top = f[y0, x0] * (1 - ax) + f[y0, x0 + 1] * ax
    bottom = f[y0 + 1, x0] * (1 - ax) + f[y0 + 1, x0 + 1] * ax
    return top * (1 - ay) + bottom * ay


def symmetric_flow(forward, backward):
    """The forward flow F of frame0 averaged with the negated backward flow B
    (frame1 towards frame0) at the points F leads to: (F(x) - B(x + F(x))) / 2
    where x + F(x) lies inside the frame, F(x) elsewhere. Both flows carry
    the same motion, but the errors of the linearisation and of the pyramid
    (which underestimate large displacements) partly cancel: on Yosemite the
    camera's direction from the symmetric flow is about twice as accurate
    (see the README). float32 (H, W, 2)."""
    h, w = forward.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    x = xx + forward[..., 0].astype(np.float64)
    y = yy + forward[..., 1].astype(np.float64)
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    inside &= np.isfinite(x) & np.isfinite(y)
    out = forward.astype(np.float32, copy=True)
    if inside.any():
        back = _bilinear(backward, x[inside], y[inside])
        out[inside] = (0.5 * (forward[inside].astype(np.float64) - back)).astype(np.float32)
    return out


class FlowPlan(_ContextChild):
    """Horn & Schunck flow for frames of ``width`` x ``height`` pixels (both
    at least 8) on ``context``, with its device buffers allocated once.

    ``alpha``: smoothness weight at the finest level for intensities in
    [0, 1] (> 0); ``levels``: pyramid levels, None (automatic: the deepest
    pyramid whose levels are all at least 8 pixels) or 1..16 (fewer when the
    coarsest level would be under 8 pixels, see ``levels_used``);
    ``iterations``: red-black SOR sweeps per warp; ``warps``: linearisations
    at the finest level (each coarser level runs twice as many); ``median``:
    the window of the median filter of the flow after each warp (5, 3, or 0
    for none); ``omega``: SOR relaxation factor in (0, 2);
    ``alpha_level_factor``: alpha is multiplied by it per coarser level
    ([0.25, 4]); ``smooth_eps``, ``data_eps``: the Charbonnier scales of the
    flow gradient (pixels per pixel) and of the brightness residual (of the
    [0, 1] range), 0 for Horn & Schunck's squares, else in [1e-4, 1e4];
    ``symmetric``: also compute the flow of frame1 towards frame0 and return
    :func:`symmetric_flow` of the two (twice the time; default True).
    ``run`` warns with a FlowWarning when its report (``last_report``) is
    suspect. Calls from several threads are serialised; close() waits for a
    call in flight. Not copyable or picklable (it owns device buffers)."""

    _KIND = "FlowPlan"
    _INSTEAD = "make another with FlowPlan(context, width, height, **options)"

    def __init__(self, context: Context, width: int, height: int, *,
                 alpha: float = DEFAULTS["alpha"], levels: int = DEFAULTS["levels"],
                 iterations: int = DEFAULTS["iterations"], warps: int = DEFAULTS["warps"],
                 median: int = DEFAULTS["median"], omega: float = DEFAULTS["omega"],
                 alpha_level_factor: float = DEFAULTS["alpha_level_factor"],
                 smooth_eps: float = DEFAULTS["smooth_eps"],
                 data_eps: float = DEFAULTS["data_eps"],
                 symmetric: bool = DEFAULTS["symmetric"]):
        if not isinstance(context, Context):
            raise TypeError(f"context must be a flowmotion.Context, got {context!r}")
        self.width, self.height = _field_size(width, height, 8, frames=True)
        self.options = _hs_options(alpha, levels, iterations, warps, median, omega,
                                   alpha_level_factor, smooth_eps, data_eps, symmetric)
        #: the FlowReport of the last run (None before one)
        self.last_report = None
        opts = ffi.new("fm_hs_options *")
        lib.fm_hs_options_init(opts)
        for name, value in self.options.items():
            if name != "symmetric":  # done here, by two runs
                setattr(opts, name, 0 if value is None else value)

        def create(cptr):
            out = ffi.new("fm_flow_plan **")
            _check(lib.fm_flow_plan_create(cptr, self.width, self.height, opts, out))
            return out[0]

        self._attach(context, create, lib.fm_flow_plan_destroy)

    @property
    def levels_used(self) -> int:
        """The number of pyramid levels actually used."""
        with self._using() as ptr:
            return int(lib.fm_flow_plan_levels(ptr))

    def run(self, frame0, frame1) -> np.ndarray:
        """The (height, width, 2) float32 flow from frame0 to frame1."""
        f0 = _frame("frame0", frame0)
        f1 = _frame("frame1", frame1)
        want = (self.height, self.width)
        for name, f in (("frame0", f0), ("frame1", f1)):
            if f.shape != want:
                raise errors.InvalidArgumentError(
                    f"{name} has shape {f.shape} but the plan is for (height, width) = {want}",
                    code=3)
        out = np.empty((self.height, self.width, 2), dtype=np.float32)
        back = np.empty_like(out) if self.options["symmetric"] else None
        rep = ffi.new("fm_flow_report *")
        with self._using() as ptr:
            _check(lib.fm_flow_plan_run(
                ptr, ffi.cast("const float *", ffi.from_buffer(f0)),
                ffi.cast("const float *", ffi.from_buffer(f1)),
                ffi.cast("float *", ffi.from_buffer(out))))
            # the report of the forward run (the backward one sees the same
            # displacements)
            _check(lib.fm_flow_plan_report(ptr, rep))
            report = self.last_report = FlowReport(rep)
            if back is not None:
                _check(lib.fm_flow_plan_run(
                    ptr, ffi.cast("const float *", ffi.from_buffer(f1)),
                    ffi.cast("const float *", ffi.from_buffer(f0)),
                    ffi.cast("float *", ffi.from_buffer(back))))
        if report.suspect:
            warnings.warn(report.message(), FlowWarning, stacklevel=_caller_level())
        return out if back is None else symmetric_flow(out, back)

    __call__ = run

    def __repr__(self):
        state = "closed" if self._ptr is None else "open"
        opts = ", ".join(f"{k}={v}" for k, v in self.options.items())
        return f"<flowmotion.FlowPlan {self.width}x{self.height} {opts} {state}>"


_cache: "OrderedDict[tuple, FlowPlan]" = OrderedDict()
_cache_lock = threading.Lock()
_CACHE_SIZE = 4


def _after_fork_in_child():
    global _cache_lock
    _cache_lock = threading.Lock()  # another thread of the parent may have held it
    _cache.clear()                  # a forked child cannot use them (see _core)


os.register_at_fork(after_in_child=_after_fork_in_child)


def _cached_plan(context, width, height, options) -> FlowPlan:
    """A FlowPlan from a small LRU cache (``options`` checked by _hs_options).
    Eviction only drops the cache's reference: a thread still inside the
    plan keeps it alive. The cached plans keep their contexts alive until
    they are evicted or the context is closed (which closes them)."""
    key = (id(context), width, height, tuple(sorted(options.items())))
    with _cache_lock:
        plan = _cache.get(key)
        if plan is not None and plan._ptr is not None and plan._context is context:
            _cache.move_to_end(key)
            return plan
    plan = FlowPlan(context, width, height, **options)
    with _cache_lock:
        _cache[key] = plan
        _cache.move_to_end(key)
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return plan


def horn_schunck(frame0, frame1, alpha: float = DEFAULTS["alpha"],
                 levels: int | None = DEFAULTS["levels"],
                 iterations: int = DEFAULTS["iterations"],
                 warps: int = DEFAULTS["warps"], median: int = DEFAULTS["median"],
                 omega: float = DEFAULTS["omega"],
                 alpha_level_factor: float = DEFAULTS["alpha_level_factor"],
                 smooth_eps: float = DEFAULTS["smooth_eps"],
                 data_eps: float = DEFAULTS["data_eps"],
                 symmetric: bool = DEFAULTS["symmetric"],
                 context: Context | None = None) -> np.ndarray:
    """The (H, W, 2) float32 Horn & Schunck flow from frame0 to frame1 (2-D
    grey images of one shape, any scale; see FlowPlan for the options), on
    ``context`` or the default context, with a cached plan per shape and
    options. Warns with a FlowWarning when the flow may be wrong (see
    FlowReport); ``FlowPlan`` gives the report itself."""
    _check_fork()
    f0 = _frame("frame0", frame0)
    f1 = _frame("frame1", frame1)
    if f0.shape != f1.shape:
        raise errors.InvalidArgumentError(
            f"frame0 and frame1 must have the same shape, got {f0.shape} and {f1.shape}", code=3)
    if context is not None and not isinstance(context, Context):
        raise TypeError(f"context must be a flowmotion.Context or None, got {context!r}")
    options = _hs_options(alpha, levels, iterations, warps, median, omega, alpha_level_factor,
                          smooth_eps, data_eps, symmetric)
    w, h = _field_size(f0.shape[1], f0.shape[0], 8, frames=True)
    if context is None:
        context = default_context()
    return _cached_plan(context, w, h, options).run(f0, f1)
