"""Random programs over the flowmotion Python API, run from two threads
(issue 10). Shared by the atheris harness tests/fuzz/fuzz_py.py (which feeds
it mutated bytes) and the seeded pytest tests/python/test_py_fuzz.py (which
feeds it seeded random bytes); it needs only numpy and flowmotion.

run_case(data) decodes ``data`` into up to 14 operations with all their
arguments, deals them to two threads and runs them against shared objects
(contexts, plans, Horn-Schunck plans). The operations: create a Context, a
Plan or a FlowPlan (sizes, cameras and options valid, extreme and of the
wrong type); estimate / estimate_many (lists, arrays, generators raising at
item k; robust=, one mask=, layout "n2hw" and order "vu") / depth / rotation_given / moments / FlowPlan.run on flows of random
shape, dtype (float32, float64, float16, int, complex, bool, object),
layout (C, Fortran, strided, reversed, unaligned, read-only) and content
(rigid motion, noise, zeros, NaN / Inf / 1e10 / huge / denormal pixels) with
random masks, methods and losses; flowmotion.estimate and horn_schunck
through their caches over more cameras / option sets than they hold;
close() of plans and contexts (also while the other thread is inside them),
dropping the last reference, copy / deepcopy / pickle, repr.

What counts as a finding (raised as Finding, an AssertionError):
  - an exception other than FlowmotionError, ValueError, TypeError or
    MemoryError (e.g. OverflowError, AttributeError, a cffi error), or an
    allowed one with an empty or multi-line message;
  - a result that breaks a documented promise: T a unit vector (zeros when
    not estimated), every number finite, n_valid equal to the valid pixels
    (mask non-zero, u and v finite and |value| <= 1e9 after conversion to
    float32; at most that for robust estimates and rotation_given, which
    skips the pixels where A T vanishes); batched results equal to
    single calls; depth (H, W) float32 without infinities, NaN at invalid
    pixels; Horn-Schunck flow (H, W, 2) float32 and finite; estimate_many's
    failure with .index == len(.completed), and == k for an iterator
    raising at item k;
  - copy / pickle of a handle not raising TypeError;
  - a thread still running after 120 s (a hang; libFuzzer's -timeout also
    catches it), or a crash (the process dies: libFuzzer / the subprocess
    of the pytest reports it);
  - an object created by the case still alive once the case has dropped
    every reference, with the cycle collector disabled (a reference cycle).

KNOWN FINDINGS, reported and not fixed in this harness author's files, are
tolerated with known() (printed once; FM_FUZZ_STRICT=1 makes them fatal):
  KP1 Plan.moments returns FM_OK with infinite sums when the camera puts
      normalised coordinates beyond ~1e7 (e.g. cy = 1e30 with fy = 30: the
      kernels' float32 x^i y^j overflow). Such cameras are absurd (issue 10,
      section 7: the C library is to refuse cameras outside a documented
      range); the estimators fail or are caught by the checks above.
  KP2 Plan.depth returns +-Inf (not NaN) where |A T|^2 / ((A T).(u - B Omega))
      exceeds the float32 range, e.g. a flow of 1e-40 px (kernels/depth.cl
      divides in float32 and tests only den != 0). Tolerated only where the
      float64 quotient is beyond 1e37.

    python pyapi.py [--seed S] [--cases N]     seeded random cases (the pytest)
    python pyapi.py --write-seeds DIR          the same inputs as fuzzing seeds
    python pyapi.py --replay FILE...           run saved inputs (regressions/py/)
"""
from __future__ import annotations

import copy
import dataclasses
import gc
import math
import os
import pickle
import struct
import sys
import threading
import weakref

import numpy as np

import flowmotion
import flowmotion.flow as fmflow

ALLOWED = (flowmotion.FlowmotionError, ValueError, TypeError, MemoryError)
BATCHED = ("bh-translation", "bh-translation-wz", "bh-translation-uv", "bh-rotation",
           "bh-general")
MAX_OPS = 14


class Finding(AssertionError):
    """A broken promise of the Python API."""


_known_seen = set()


def known(kid: str, what: str) -> bool:
    """True (tolerate) for a known finding, after a note on its first
    occurrence; False under FM_FUZZ_STRICT=1."""
    if os.environ.get("FM_FUZZ_STRICT") == "1":
        return False
    if kid not in _known_seen:
        _known_seen.add(kid)
        print(f"pyapi: known finding {kid} (reported, not fixed): {what}", file=sys.stderr,
              flush=True)
    return True


def _extreme_camera(cam, w, h):
    """Normalised coordinates beyond 1e7 somewhere in the field (KP1)."""
    return max(abs(cam.cx) + w, abs(cam.cy) + h) > 1e7 * min(cam.fx, cam.fy)


class Boom(Exception):
    """Raised by a generator at item k (estimate_many must report .index k)."""


class Source:
    """Decisions read from bytes; zeros once they run out."""

    def __init__(self, data: bytes):
        self.data, self.pos = data, 0

    def byte(self) -> int:
        if self.pos >= len(self.data):
            return 0
        self.pos += 1
        return self.data[self.pos - 1]

    def below(self, n: int) -> int:
        if n <= 1:
            return 0
        v = self.byte() if n <= 256 else self.byte() | self.byte() << 8
        return v % n

    def pick(self, seq):
        return seq[self.below(len(seq))]

    def chance(self, k: int) -> bool:
        return self.below(k) == 0

    def real(self) -> float:
        raw = bytes(self.byte() for _ in range(8))
        return struct.unpack("<d", raw)[0]

    def uniform(self, lo, hi) -> float:
        return lo + (hi - lo) * (self.byte() | self.byte() << 8) / 65535.0

    def seed(self) -> int:
        return self.byte() | self.byte() << 8 | self.byte() << 16


# -- argument generators: each returns a value (valid or not) ---------------------
VALID_SIZES = (3, 4, 5, 7, 8, 9, 12, 16, 17, 24, 31, 32, 40, 48)
BAD_SIZES = (0, 2, -1, -2 ** 31, 2 ** 31, 2 ** 31 - 1, 2 ** 40, -2 ** 70, "8", 8.0, True, None,
             np.int64(16), np.uint8(9), [8])


def gen_size(src, valid=VALID_SIZES):
    return src.pick(valid) if not src.chance(10) else src.pick(BAD_SIZES)


def gen_real(src, typical):
    k = src.below(16)
    if k < 11:
        return typical
    return src.pick([0.0, -1.0, 1e-6, 1e30, float("nan"), float("inf"), "55", True, None,
                     np.float32(typical), 10 ** 400, src.real()])


def gen_camera(src, w, h):
    """Camera arguments, and whether to pass a Camera or something else."""
    w = w if isinstance(w, int) and 0 < w < 10 ** 6 else 32
    h = h if isinstance(h, int) and 0 < h < 10 ** 6 else 24
    f = src.pick([0.5, 1.0, 0.8, 2.0, 5.0, 0.05]) * w
    args = (gen_real(src, f), gen_real(src, f * src.uniform(0.8, 1.2)),
            gen_real(src, src.uniform(-0.5, 1.5) * (w - 1)),
            gen_real(src, src.uniform(-0.5, 1.5) * (h - 1)))
    return args if not src.chance(24) else ("tuple", args)


def make_camera(args):
    if args and args[0] == "tuple":
        return tuple(args[1])  # not a Camera: refused
    return flowmotion.Camera(*args)


PLAN_OPTIONS = {
    "spacing": [1, 2, 4, 8, 16, 0, -1, [8], 2 ** 31, 8.0],
    "mask_size": [3, 5, 7, 9, 31, 33, 4, 1, "7"],
    "separable": [True, False, 0, 1, 2, [1], np.bool_(True)],
    "sigma_n": [0.0, 0.5, 0.01, -1.0, float("nan"), float("inf"), 1e10, 1e200, "0.1", 1j],
    "seed": [0, 1, 12345, 2 ** 64 - 1, 2 ** 64, -1, 1.5],
    "max_iterations": [1, 3, 10, 0, -1, 2 ** 31, None],
    "colour": ["blue"],
}


def gen_plan_options(src):
    out = {}
    for _ in range(src.below(4) if src.chance(2) else 0):
        name = src.pick(list(PLAN_OPTIONS))
        if name == "colour" and not src.chance(4):
            continue
        out[name] = src.pick(PLAN_OPTIONS[name])
    return out


HS_OPTIONS = {
    "alpha": [0.15, 0.05, 1.0, 0.0, -1.0, 1e-20, float("nan"), [0.1], "0.1"],
    "levels": [1, 2, 3, 0, 17, 2 ** 40, 2.0],
    "iterations": [1, 2, 4, 0, -5],
    "warps": [1, 2, 0, 1001],
    "median": [0, 3, 5, 4, 7, None],
    "omega": [1.0, 1.5, 1.9, 0.0, 2.0, float("inf")],
}


def gen_hs_options(src):
    out = {"levels": 1 + src.below(2), "iterations": 1 + src.below(3), "warps": 1}
    for _ in range(src.below(3)):
        name = src.pick(list(HS_OPTIONS))
        out[name] = src.pick(HS_OPTIONS[name])
    return out


METHOD_NAMES = tuple(flowmotion.METHODS) + ("bh-translation\0junk", "", "BH-GENERAL", 3, None,
                                            b"bh-general", "subspace-optimized ")
ROBUST = (None,) * 6 + ("cauchy", "huber", "tukey", "Tukey", ["tukey"], 1)


def gen_method(src):
    return src.pick(flowmotion.METHODS) if not src.chance(12) else src.pick(METHOD_NAMES)


# flows: a spec decoded now, materialised for the plan it meets
@dataclasses.dataclass
class FlowSpec:
    shape_kind: int
    dtype: object
    layout: str
    content: str
    scale: float
    specials: list
    seed: int
    T: tuple
    omega: tuple


DTYPES = [np.float32] * 5 + [np.float64] * 2 + [np.float16, np.int32, np.complex64, np.bool_,
                                                object]
LAYOUTS = ["c"] * 4 + ["fortran", "strided", "reversed", "unaligned", "readonly", "list"]
SPECIALS = [float("nan"), float("inf"), -float("inf"), 1e10, -1e10, 1e9, 1e38, 1e-40, 0.0]


def gen_flow(src) -> FlowSpec:
    shape_kind = 0 if not src.chance(10) else 1 + src.below(6)
    specials = []
    if src.chance(3):
        for _ in range(1 + src.below(4)):
            specials.append((src.pick(SPECIALS), src.below(3), src.uniform(0, 1)))
    return FlowSpec(shape_kind, src.pick(DTYPES), src.pick(LAYOUTS),
                    src.pick(["motion"] * 4 + ["noise", "zeros", "const", "rotation"]),
                    src.pick([1.0, 1.0, 1e-3, 1e3, 1e-30, 1e30]), specials, src.seed(),
                    (src.uniform(-1, 1), src.uniform(-1, 1), src.uniform(-1, 1)),
                    tuple(src.uniform(-0.01, 0.01) for _ in range(3)))


def _motion_field(w, h, cam, T, omega, depth):
    """Instantaneous rigid-motion flow in pixels ([BH] eq. 2-3 with the
    README's A and B), a fuzzing input only."""
    x = (np.arange(w) - cam.cx) / cam.fx
    y = (np.arange(h)[:, None] - cam.cy) / cam.fy
    x, y = np.broadcast_to(x, (h, w)), np.broadcast_to(y, (h, w))
    Tx, Ty, Tz = T
    wx, wy, wz = omega
    u = (-Tx + x * Tz) / depth + (x * y * wx - (1 + x * x) * wy + y * wz)
    v = (-Ty + y * Tz) / depth + ((1 + y * y) * wx - x * y * wy - x * wz)
    return np.stack([u * cam.fx, v * cam.fy], axis=-1)


def make_flow(spec: FlowSpec, w, h, cam):
    rng = np.random.default_rng(spec.seed)
    shape = [(h, w, 2), (h, w), (h + 1, w, 2), (h, w, 3), (0, w, 2), (h, w, 2, 1),
             (w, h, 2)][spec.shape_kind]
    if spec.shape_kind == 0 and spec.content in ("motion", "rotation") and cam is not None:
        T = spec.T if spec.content == "motion" else (0.0, 0.0, 0.0)
        with np.errstate(all="ignore"):
            flow = _motion_field(w, h, cam, T, spec.omega, rng.uniform(1, 5, (h, w)))
            flow = flow + rng.normal(0, 0.01, flow.shape)
    elif spec.content == "zeros":
        flow = np.zeros(shape)
    elif spec.content == "const":
        flow = np.full(shape, rng.normal())
    else:
        flow = rng.normal(0, 1, shape)
    with np.errstate(all="ignore"):
        flow = flow * spec.scale
        flat = flow.reshape(-1)
        for value, count, frac in spec.specials:
            if flat.size:
                idx = rng.integers(0, flat.size, 1 + count * flat.size // 8) if frac > 0.5 \
                    else rng.integers(0, flat.size, 1 + count)
                flat[idx] = value
        if spec.dtype is object:
            flow = flow.astype(object)
        elif spec.dtype is np.bool_:
            flow = flow > 0
        elif np.dtype(spec.dtype).kind in "iu":
            flow = np.nan_to_num(flow, posinf=0, neginf=0).clip(-1e6, 1e6).astype(spec.dtype)
        else:
            flow = flow.astype(spec.dtype)
    return _layout(flow, spec.layout)


def _layout(a, layout):
    if a.dtype == object or layout == "c":
        return np.ascontiguousarray(a)
    if layout == "fortran":
        return np.asfortranarray(a)
    if layout == "strided":
        big = np.zeros(a.shape[:-1] + (a.shape[-1] * 2,), a.dtype) if a.ndim else a
        if a.ndim:
            big[..., ::2] = a
            return big[..., ::2]
        return a
    if layout == "reversed":
        r = np.ascontiguousarray(a[::-1] if a.ndim else a)
        return r[::-1] if a.ndim else r
    if layout == "unaligned":
        buf = bytearray(a.nbytes + 1)
        out = np.frombuffer(buf, a.dtype, a.size, offset=1).reshape(a.shape)
        out[...] = a
        return out
    if layout == "readonly":
        out = a.copy()
        out.flags.writeable = False
        return out
    return a.tolist() if a.size < 2000 else a  # a nested list


@dataclasses.dataclass
class MaskSpec:
    kind: str
    p: float
    seed: int


def gen_mask(src):
    if src.chance(2):
        return None
    return MaskSpec(src.pick(["bool", "bool", "uint8", "int64", "float32", "shape", "none",
                              "object"]), src.uniform(0, 1), src.seed())


def make_mask(spec, w, h):
    if spec is None:
        return None
    rng = np.random.default_rng(spec.seed)
    m = rng.random((h, w)) < spec.p
    if spec.kind == "uint8":
        return (m * rng.integers(1, 256, (h, w))).astype(np.uint8)
    if spec.kind == "int64":
        return m.astype(np.int64) * -3
    if spec.kind == "float32":
        return m.astype(np.float32)
    if spec.kind == "shape":
        return np.ones((w, h + 1), bool)
    if spec.kind == "none":
        return np.zeros((h, w), bool)
    if spec.kind == "object":
        return m.astype(object)
    return m


# -- checks -----------------------------------------------------------------------
def _f32(a):
    with np.errstate(all="ignore"):
        return np.ascontiguousarray(a, dtype=np.float32)


def valid_pixels(flow, mask):
    f = _f32(flow)
    ok = np.isfinite(f).all(axis=-1) & (np.abs(np.nan_to_num(f)) <= 1e9).all(axis=-1)
    if mask is not None:
        ok &= np.asarray(mask) != 0
    return int(ok.sum())


def check_exception(exc, what):
    if not isinstance(exc, ALLOWED):
        raise Finding(f"{what}: unexpected {type(exc).__name__}: {exc!r}") from exc
    text = str(exc)
    if not text.strip():
        raise Finding(f"{what}: {type(exc).__name__} with an empty message") from exc
    if "\n" in text and not isinstance(exc, flowmotion.BuildError):
        raise Finding(f"{what}: a multi-line message: {text!r}") from exc
    if isinstance(exc, flowmotion.FlowmotionError) and not isinstance(exc.code, int):
        raise Finding(f"{what}: .code is {exc.code!r}") from exc


def check_motion(m, flow, mask, method, robust, what):
    if not isinstance(m, flowmotion.Motion):
        raise Finding(f"{what}: returned {type(m).__name__}")
    nums = [m.condition, m.residual, m.sigma_n, m.translation_evidence]
    arrays = [m.T, m.omega, m.eigenvalues, m.eigenvectors]
    if not all(math.isfinite(v) for v in nums) or not all(np.isfinite(a).all() for a in arrays):
        raise Finding(f"{what}: a non-finite number in a successful result: {m!r} "
                      f"eig {m.eigenvalues} ev {m.eigenvectors.tolist()} sigma {m.sigma_n} "
                      f"evidence {m.translation_evidence}")
    norm = float(np.linalg.norm(m.T))
    if m.has_translation and abs(norm - 1) > 1e-6:
        raise Finding(f"{what}: |T| = {norm!r} with has_translation")
    if not m.has_translation and norm != 0:
        raise Finding(f"{what}: T = {m.T} without has_translation")
    expected = valid_pixels(flow, mask)
    if method == "rotation-given":  # pixels where A T vanishes (the FOE) carry nothing
        if not 0 < m.n_valid <= expected:
            raise Finding(f"{what}: n_valid {m.n_valid} of {expected} valid pixels")
    elif robust is None and m.n_valid != expected:
        raise Finding(f"{what}: n_valid {m.n_valid}, but {expected} pixels are valid")
    if robust is not None and not 0 < m.n_valid <= expected:
        raise Finding(f"{what}: robust n_valid {m.n_valid} of {expected} valid pixels")
    if m.method != method:
        raise Finding(f"{what}: .method {m.method!r} for {method!r}")


def same_motion(a, b):
    return (np.array_equal(a.T, b.T) and np.array_equal(a.omega, b.omega)
            and a.n_valid == b.n_valid and a.flags == b.flags)


# -- the world the two threads share ----------------------------------------------------
class World:
    def __init__(self, shared):
        self.lock = threading.Lock()
        self.contexts = [shared]
        self.plans = []
        self.flowplans = []
        self.created = []  # weak references to every object this case made
        self.findings = []
        self.cams = []     # cameras for flowmotion.estimate: more than its cache holds

    def add(self, kind, obj):
        with self.lock:
            getattr(self, kind).append(obj)
            self.created.append((type(obj).__name__, weakref.ref(obj)))

    def get(self, kind, index):
        with self.lock:
            items = getattr(self, kind)
            return items[index % len(items)] if items else None

    def drop(self, kind, index):
        with self.lock:
            items = getattr(self, kind)
            if items:
                del items[index % len(items)]


def _plan_flow(plan, spec):
    return make_flow(spec, plan.width, plan.height, plan.camera)


# Each op decoder reads its arguments now and returns a function of the world.
def op_context(src):
    device = src.pick([None] * 6 + [0, "cpu", "pthread", "no-such", "a\0b", 1.5, True, -1,
                                    10 ** 30])

    def run(world, local):
        world.add("contexts", flowmotion.Context(device))
    return run


def op_plan(src):
    ci, w, h = src.byte(), gen_size(src), gen_size(src)
    cam = gen_camera(src, w, h)
    opts = gen_plan_options(src)
    ctor = src.below(2)

    def run(world, local):
        ctx = world.get("contexts", ci)
        camera = make_camera(cam)
        plan = ctx.plan(w, h, camera, **opts) if ctor else flowmotion.Plan(ctx, w, h, camera,
                                                                         **opts)
        world.add("plans", plan)
    return run


def op_flowplan(src):
    ci = src.byte()
    w, h = gen_size(src, (8, 9, 12, 16, 24, 31, 40)), gen_size(src, (8, 10, 16, 24, 33))
    opts = gen_hs_options(src)

    def run(world, local):
        world.add("flowplans", fmflow.FlowPlan(world.get("contexts", ci), w, h, **opts))
    return run


def op_estimate(src):
    pi, spec, mspec = src.byte(), gen_flow(src), gen_mask(src)
    method, robust = gen_method(src), src.pick(ROBUST)

    def run(world, local):
        plan = world.get("plans", pi)
        if plan is None:
            return
        flow = _plan_flow(plan, spec)
        mask = make_mask(mspec, plan.width, plan.height)
        m = plan.estimate(flow, method=method, mask=mask, robust=robust)
        check_motion(m, flow, mask, method, robust, "estimate")
        if robust is not None and (m.weights is None or m.weights.shape !=
                                   (plan.height, plan.width)):
            raise Finding("robust estimate without a weight map of the field's shape")
        local["motion"] = m
    return run


def op_estimate_many(src):
    pi, n = src.byte(), src.below(7)
    specs = [gen_flow(src) for _ in range(n)]
    mspecs = [gen_mask(src) for _ in range(n)] if src.chance(3) else None
    container = src.pick(["array", "list", "generator", "generator", "boom"])
    boom_at = src.below(n + 1)
    chunk = src.pick([1, 2, 3, 64, 0, -1, 2.0, True])
    method = gen_method(src)
    # issue 13's arguments (robust=, one mask=, layout=, order=), drawn from
    # the bytes already read so that older inputs keep their meaning
    extra = np.random.default_rng([s.seed for s in specs] + [n, boom_at, 13])
    robust = extra.choice(np.array([None, None, None, "tukey", "cauchy"], object))
    one_mask = bool(extra.integers(0, 3) == 0)
    layout = str(extra.choice(["nhw2", "nhw2", "n2hw"]))
    order = str(extra.choice(["uv", "uv", "vu"]))

    def run(world, local):
        plan = world.get("plans", pi)
        if plan is None:
            return
        flows = [_plan_flow(plan, s) for s in specs]
        masks = None if mspecs is None else [make_mask(s, plan.width, plan.height)
                                             for s in mspecs]
        checked_flows = flows        # what the results are checked against
        if layout != "nhw2" or order != "uv":
            def relayout(f):
                # a nested list is accepted like an array, so it is re-laid out
                # too (and stays a list); leaving it as it was made the library
                # read its (u, v) as (v, u) and the batch differ from the single
                # call on the original (a harness error found by fuzz_py in CI)
                as_list = isinstance(f, list)
                if as_list:
                    try:
                        f = np.asarray(f)
                    except (ValueError, TypeError):
                        return f   # ragged: refused anyway
                if not isinstance(f, np.ndarray) or f.ndim != 3 or f.shape[2] != 2:
                    return f.tolist() if as_list else f   # a bad shape: refused anyway
                if order == "vu":
                    f = f[..., ::-1]
                f = np.moveaxis(f, -1, 0) if layout == "n2hw" else f
                return f.tolist() if as_list else f
            flows = [relayout(f) for f in flows]
        kw = {"robust": robust, "layout": layout, "order": order}
        if one_mask and masks:
            kw["mask"], masks = masks[0], [masks[0]] * n
        if container == "array":
            try:
                arg = np.stack([np.asarray(f) for f in flows]) if flows else \
                    np.zeros((0, plan.height, plan.width, 2), np.float32)
                marg = None if masks is None else np.stack(
                    [np.ones((plan.height, plan.width), bool) if m is None else m
                     for m in masks])
            except (ValueError, TypeError):
                return  # numpy refuses to stack these: nothing of ours to test
        elif container == "list":
            arg, marg = flows, masks
        else:
            def gen(items, stop):
                for i, x in enumerate(items):
                    if i == stop:
                        raise Boom(f"item {i}")
                    yield x
            stop = boom_at if container == "boom" else -1
            arg = gen(flows, stop)
            marg = None if masks is None else gen(masks, -1)
        if container == "array" and marg is not None and any(m is None for m in masks):
            marg = None
        if "mask" in kw:
            marg = None
            if kw["mask"] is None:
                masks = None
        try:
            out = plan.estimate_many(arg, method=method, masks=marg, chunk=chunk, **kw)
        except Boom as exc:
            if exc.index != boom_at or len(exc.completed) != boom_at:
                raise Finding(f"estimate_many: the iterator raised at item {boom_at}, "
                              f".index {exc.index}, {len(exc.completed)} completed") from None
            out = exc.completed
        except ALLOWED as exc:
            index = getattr(exc, "index", None)
            completed = getattr(exc, "completed", None)
            if index is None or completed is None or index != len(completed):
                raise Finding(f"estimate_many failed without a consistent .index / "
                              f".completed: {exc!r}, index {index}") from None
            if container == "boom" and index > boom_at:
                raise Finding(f"estimate_many: .index {index} beyond the iterator's failure "
                              f"at {boom_at}") from None
            raise
        else:
            if container == "boom" and boom_at < n:
                raise Finding("estimate_many swallowed the iterator's exception")
            want = n if container != "boom" else min(n, boom_at)
            if len(out) != want:
                raise Finding(f"estimate_many returned {len(out)} results for {want} fields")
        used = masks is not None and (marg is not None or "mask" in kw)
        for i, m in enumerate(out):
            mask = masks[i] if used else None
            check_motion(m, checked_flows[i], mask, method, robust, f"estimate_many[{i}]")
            if robust is not None and (m.weights is None or m.weights.shape !=
                                       (plan.height, plan.width)):
                raise Finding("robust estimate_many without a weight map per field")
        if out and (method in BATCHED or robust is not None):
            mask = masks[0] if used else None
            one = plan.estimate(checked_flows[0], method=method, mask=mask, robust=robust)
            if not same_motion(one, out[0]):
                raise Finding(f"batched result {out[0]!r} differs from the single call {one!r}")
    return run


def gen_vector(src):
    return src.pick([(0.3, -0.2, 0.9), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1e200, 1e200, 1e200),
                     (float("nan"), 0, 1), (1e-300, 0, 0), [1, 2], ["a", "b", "c"], "xyz",
                     np.array([0.1, 0.2, 0.3], np.float32), (1j, 0, 0), None])


def op_depth(src):
    pi, spec, mspec = src.byte(), gen_flow(src), gen_mask(src)
    use_last = src.chance(2)
    T, omega = gen_vector(src), gen_vector(src)
    flags = src.pick([1, 3, 0, 2, 2 ** 32, -1, 1.5, True])

    def run(world, local):
        plan = world.get("plans", pi)
        if plan is None:
            return
        flow = _plan_flow(plan, spec)
        mask = make_mask(mspec, plan.width, plan.height)
        motion = local.get("motion") if use_last else None
        if motion is None:
            motion = flowmotion.Motion(T=T, omega=omega, eigenvalues=np.zeros(3),
                                       eigenvectors=np.eye(3), condition=1.0, residual=0.0,
                                       n_valid=1, method="made-up", flags=flags)
        z = plan.depth(flow, motion, mask=mask)
        if not isinstance(z, np.ndarray) or z.dtype != np.float32 or \
                z.shape != (plan.height, plan.width):
            raise Finding(f"depth: {type(z)} {getattr(z, 'dtype', '')} {getattr(z, 'shape', '')}")
        if np.isinf(z).any():
            q = _depth64(plan, flow, motion)
            if not (np.abs(q[np.isinf(z)]) > 1e37).all() or not known(
                    "KP2", "depth +-Inf where the quotient overflows float32"):
                raise Finding("depth: infinite values (NaN marks what is undefined)")
        f = _f32(flow)
        bad = ~(np.isfinite(f).all(axis=-1) & (np.abs(np.nan_to_num(f)) <= 1e9).all(axis=-1))
        if mask is not None:
            bad |= np.asarray(mask) == 0
        if not np.isnan(z[bad]).all():
            raise Finding("depth: a number at an invalid pixel")
    return run


def _depth64(plan, flow, motion):
    """[EB] eq. 15 in float64 (for KP2): |A T|^2 / ((A T).(u - B Omega)),
    normalised units, T normalised as the C library does."""
    cam, w, h = plan.camera, plan.width, plan.height
    f = _f32(flow).astype(np.float64)
    T = np.asarray(motion.T, np.float64)
    T = T / np.linalg.norm(T)
    wx, wy, wz = np.asarray(motion.omega, np.float64)
    x = np.broadcast_to((np.arange(w) - cam.cx) / cam.fx, (h, w))
    y = np.broadcast_to((np.arange(h)[:, None] - cam.cy) / cam.fy, (h, w))
    ax, ay = -T[0] + x * T[2], -T[1] + y * T[2]
    u = f[..., 0] / cam.fx - (x * y * wx - (1 + x * x) * wy + y * wz)
    v = f[..., 1] / cam.fy - ((1 + y * y) * wx - x * y * wy - x * wz)
    with np.errstate(all="ignore"):
        return (ax * ax + ay * ay) / (ax * u + ay * v)


def op_rotation_given(src):
    pi, spec, mspec, T = src.byte(), gen_flow(src), gen_mask(src), gen_vector(src)

    def run(world, local):
        plan = world.get("plans", pi)
        if plan is None:
            return
        flow = _plan_flow(plan, spec)
        mask = make_mask(mspec, plan.width, plan.height)
        m = plan.rotation_given(flow, T, mask=mask)
        check_motion(m, flow, mask, "rotation-given", None, "rotation_given")
    return run


def op_moments(src):
    pi, spec, mspec = src.byte(), gen_flow(src), gen_mask(src)

    def run(world, local):
        plan = world.get("plans", pi)
        if plan is None:
            return
        flow = _plan_flow(plan, spec)
        mask = make_mask(mspec, plan.width, plan.height)
        mo = plan.moments(flow, mask=mask)
        if mo["n_valid"] != valid_pixels(flow, mask):
            raise Finding(f"moments: n_valid {mo['n_valid']} of {valid_pixels(flow, mask)}")
        if not all(np.isfinite(v).all() for k, v in mo.items() if k != "n_valid"):
            if _extreme_camera(plan.camera, plan.width, plan.height) and known(
                    "KP1", f"moments with infinite sums for {plan.camera}"):
                return
            f = _f32(flow)
            bad = [k for k, v in mo.items() if k != "n_valid" and not np.isfinite(v).all()]
            raise Finding(f"moments: non-finite sums {bad} ({plan.width} x {plan.height}, "
                          f"{plan.camera}, max |flow| {np.nanmax(np.abs(np.where(np.isinf(f), np.nan, f)), initial=0):.3g})")
    return run


def gen_frames(src):
    return (src.pick([np.float32] * 3 + [np.uint8, np.float64, np.int16, np.bool_, object]),
            src.seed(), src.below(8), src.pick(["c", "c", "fortran", "strided", "readonly"]))


def make_frames(spec, w, h):
    dtype, seed, kind, layout = spec
    rng = np.random.default_rng(seed)
    shapes = [(h, w)] * 5 + [(h, w, 3), (h + 1, w), (w,)]
    shape = shapes[kind % len(shapes)]
    a = rng.random(shape) * 255
    b = np.roll(a, 1, axis=-1) if a.ndim > 1 else a
    if kind == 4:
        a = a.copy()
        a.reshape(-1)[0] = np.nan
    out = []
    for f in (a, b):
        with np.errstate(all="ignore"):
            f = f.astype(dtype) if dtype is not object else f.astype(object)
        out.append(_layout(f, layout) if f.dtype != object else f)
    return out


def op_run(src):
    fi, spec = src.byte(), gen_frames(src)

    def run(world, local):
        fp = world.get("flowplans", fi)
        if fp is None:
            return
        f0, f1 = make_frames(spec, fp.width, fp.height)
        flow = fp.run(f0, f1)
        if flow.dtype != np.float32 or flow.shape != (fp.height, fp.width, 2) or \
                not np.isfinite(flow).all():
            raise Finding(f"FlowPlan.run: {flow.dtype} {flow.shape}, finite "
                          f"{np.isfinite(flow).all()}")
        n = fp.levels_used
        if not 1 <= n <= fp.options["levels"]:
            raise Finding(f"levels_used {n} for levels={fp.options['levels']}")
    return run


def op_horn_schunck(src):
    spec, opts = gen_frames(src), gen_hs_options(src)
    w, h = src.pick([8, 12, 16, 20]), src.pick([8, 10, 16])
    shared = src.chance(2)

    def run(world, local):
        f0, f1 = make_frames(spec, w, h)
        # the shared context or the default one: the cache keeps its plans'
        # contexts alive, so a per-case context would outlive the case
        ctx = world.contexts[0] if shared and world.contexts else None
        flow = fmflow.horn_schunck(f0, f1, context=ctx, **opts)
        if flow.dtype != np.float32 or flow.shape != np.shape(f0) + (2,) or \
                not np.isfinite(flow).all():
            raise Finding(f"horn_schunck({spec}, {opts}): {flow.dtype} {flow.shape}, "
                          f"{int((~np.isfinite(flow)).sum())} non-finite values")
    return run


def op_cached_estimate(src):
    w, h = src.pick([8, 12, 16, 24]), src.pick([6, 9, 12])
    k = src.below(12)  # 12 cameras over a cache of 8
    spec, method, opts = gen_flow(src), gen_method(src), gen_plan_options(src)

    def run(world, local):
        cam = flowmotion.Camera(0.8 * w + k, 0.8 * w + k, (w - 1) / 2, (h - 1) / 2)
        flow = make_flow(spec, w, h, cam)
        m = flowmotion.estimate(flow, cam, method=method, **opts)
        check_motion(m, flow, None, method, None, "flowmotion.estimate")
    return run


def op_close(src):
    kind, index = src.pick(["plans", "plans", "flowplans", "contexts"]), src.byte()
    shared_too = src.chance(8)

    def run(world, local):
        if kind == "contexts" and index % max(len(world.contexts), 1) == 0 and not shared_too:
            return
        obj = world.get(kind, index)
        if obj is not None:
            obj.close()
            obj.close()  # idempotent
    return run


def op_drop(src):
    kind, index = src.pick(["plans", "flowplans", "contexts"]), src.byte()

    def run(world, local):
        if kind == "contexts" and index % max(len(world.contexts), 1) == 0:
            return  # keep the shared context in the list (it outlives the case)
        world.drop(kind, index)
    return run


def op_copy(src):
    kind, index = src.pick(["plans", "flowplans", "contexts", "camera", "motion"]), src.byte()
    how = src.pick(["copy", "deepcopy", "pickle"])

    def run(world, local):
        if kind == "camera":
            obj = flowmotion.Camera(50.0, 51.0, 10.0, 12.0)
        elif kind == "motion":
            obj = local.get("motion")
        else:
            obj = world.get(kind, index)
        if obj is None:
            return
        try:
            if how == "copy":
                back = copy.copy(obj)
            elif how == "deepcopy":
                back = copy.deepcopy(obj)
            else:
                back = pickle.loads(pickle.dumps(obj))
        except TypeError:
            if kind in ("camera", "motion"):
                raise Finding(f"{how} of a {type(obj).__name__} raised TypeError") from None
            return
        if kind not in ("camera", "motion"):
            raise Finding(f"{how} of a {type(obj).__name__} did not raise TypeError")
        if kind == "camera" and back != obj:
            raise Finding(f"{how} of a Camera changed it")
    return run


def op_repr(src):
    kind, index = src.pick(["plans", "flowplans", "contexts"]), src.byte()

    def run(world, local):
        obj = world.get(kind, index)
        if obj is not None:
            text = repr(obj)
            if not text.startswith("<flowmotion."):
                raise Finding(f"repr {text!r}")
    return run


OPS = [(op_plan, 4), (op_flowplan, 2), (op_context, 0), (op_estimate, 8),
       (op_estimate_many, 4), (op_depth, 3), (op_rotation_given, 2), (op_moments, 2),
       (op_run, 3), (op_horn_schunck, 1), (op_cached_estimate, 3), (op_close, 2),
       (op_drop, 2), (op_copy, 2), (op_repr, 1)]
_WEIGHTED = [op for op, w in OPS for _ in range(w)]


def decode(data: bytes):
    """(thread 0 ops, thread 1 ops, whether the case makes a new context)."""
    src = Source(data)
    new_context = src.below(32) == 0
    programs = ([], [])
    if new_context:
        programs[0].append(op_context(src))
    n = 1 + src.below(MAX_OPS)
    for _ in range(n):
        thread = src.below(2)
        # first ops make something to work on
        programs[thread].append(op_plan(src) if len(programs[0]) + len(programs[1]) < 1
                                else src.pick(_WEIGHTED)(src))
    return programs


_shared = None


def shared_context():
    global _shared
    if _shared is None or _shared._ptr is None:
        _shared = flowmotion.Context()
    return _shared


def _thread(world, program, slot):
    local = {}
    for k, op in enumerate(program):
        try:
            op(world, local)
        except Finding as exc:
            world.findings.append(f"thread {slot} op {k}: {exc}")
            return
        except Boom as exc:
            world.findings.append(f"thread {slot} op {k}: Boom escaped: {exc!r}")
            return
        except BaseException as exc:  # noqa: BLE001 - judged here
            try:
                check_exception(exc, f"thread {slot} op {k} ({op.__qualname__.split('.')[0]})")
            except Finding as finding:
                world.findings.append(str(finding))
                return
            del exc


def run_case(data: bytes):
    """Decode and run one case; raise Finding on a broken promise."""
    programs = decode(data)
    world = World(shared_context())
    gc_was = gc.isenabled()
    gc.disable()
    try:
        threads = [threading.Thread(target=_thread, args=(world, programs[k], k), daemon=True)
                   for k in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
            if t.is_alive():
                raise Finding("a thread is still running after 120 s (a hang)")
        del threads, programs
        findings = world.findings
        created = world.created
        del world
        if findings:
            raise Finding("; ".join(findings))
        alive = [name for name, ref in created if ref() is not None]
        if alive:
            raise Finding(f"still alive after the case dropped them (a reference cycle): {alive}")
    finally:
        if gc_was:
            gc.enable()


def random_input(rng):
    """A seeded case: 8-399 random bytes (the seeds and the pytest's cases)."""
    return rng.integers(0, 256, int(rng.integers(8, 400)), dtype=np.uint8).tobytes()


def main(argv=None):
    """Seeded random cases: bytes of random length from numpy's generator."""
    import argparse
    import time
    import warnings
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=20261214)
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--write-seeds", metavar="DIR",
                    help="write the cases' inputs to DIR (the fuzzer's seeds) instead")
    ap.add_argument("--replay", nargs="+", metavar="FILE",
                    help="run these inputs (e.g. tests/fuzz/regressions/py/*) instead")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # numpy's cast warnings on extreme inputs
    if args.replay:
        bad = 0
        for path in args.replay:
            with open(path, "rb") as f:
                data = f.read()
            try:
                run_case(data)
            except Finding as exc:
                bad += 1
                print(f"{path}: {exc}", flush=True)
        print(f"pyapi: {len(args.replay)} inputs replayed, {bad} findings", flush=True)
        return 1 if bad else 0
    rng = np.random.default_rng(args.seed)
    if args.write_seeds:
        os.makedirs(args.write_seeds, exist_ok=True)
        for i in range(args.cases):
            data = random_input(rng)
            with open(os.path.join(args.write_seeds, f"seed-{args.seed}-{i:04d}"), "wb") as f:
                f.write(data)
        return 0
    t0, bad = time.time(), 0
    for i in range(args.cases):
        data = random_input(rng)
        try:
            run_case(data)
        except Finding as exc:
            bad += 1
            print(f"case {i} (seed {args.seed}, input {data.hex()}): {exc}", flush=True)
    print(f"pyapi: {args.cases} cases, {bad} findings, {time.time() - t0:.1f} s", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
