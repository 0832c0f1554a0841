#!/usr/bin/env python3
"""The libflowmotion benchmark: one command, a few minutes.

    .venv/bin/python bench/run.py            # full run (a few minutes)
    .venv/bin/python bench/run.py --quick    # a ~1 minute subset

Writes bench/results/bench.json (everything measured), bench.md (the tables)
and bench.png (with matplotlib; skipped without it); --quick writes to
bench/results/quick/ unless --out is given.

What it measures, all in one run on the same synthetic inputs (general
motion: T 31 deg off the optical axis, Omega = (2, -1, 3) mrad/frame, depth
uniform in [2, 10], Gaussian flow noise of 0.1 px):

* fields/s and ms/field of every method at 320x240, 640x480, 1280x720 and
  1920x1080, for S = 8 (all methods; S only matters to subspace-*) and S = 1
  (subspace-*, full 7x7 mask; subspace-biased also with the separable mask),
  single field (Plan.estimate) and batched (Plan.estimate_many on an
  (N, H, W, 2) array); median and interquartile range of repeated runs after
  one warm-up call, with repeats capped adaptively by a time budget per cell;
  and robust (Tukey, Cauchy, Huber) bh-translation, bh-general, bh-ml2 and
  subspace-whitened, single calls, at 320x240 and 640x480;
* vectorised numpy implementations (bench/numpy_impl.py) of bh-translation,
  bh-rotation, subspace-biased at S = 8 and dense S = 1, checked to give the
  library's T (and Omega) within stated tolerances;
* OpenCV (optional: opencv-python-headless) findEssentialMat with
  USAC_MAGSAC + recoverPose (distanceThresh 1e6) on correspondences from the
  flow, 2,000 sampled points and all points, its accuracy beside the
  library's general-motion methods on an instantaneous scene (flow from the
  motion-field model, what the library assumes) and on its finite-motion
  version (every point moved by R = Rodrigues(-Omega), t = -T and
  reprojected: the exact two-view problem OpenCV solves);
* the bandwidth bound: bench/bandwidth.c (plain OpenCL) streams the field's
  bytes once with a read-only kernel, and a memcpy; single-pass methods are
  reported as a multiple of the read kernel's time;
* cost against image size (least-squares slope in ns/pixel, intercept, R^2
  and the log-log exponent) and against the number of PoCL threads
  (sub-benchmarks in subprocesses with POCL_MAX_PTHREAD_COUNT, PoCL 3.1's
  variable, and POCL_CPU_MAX_CU_COUNT, its name from PoCL 4.0, both set);
* context creation time with a warm and with a cold PoCL kernel cache;
* Horn-Schunck flow (bench/flow_hs.py): error and time per pair on Yosemite,
  scikit-image's stereo_motorcycle and 40-60 px synthetic motions, beside
  OpenCV's DIS (medium) and Farneback, and the Yosemite camera translation
  from each flow;
* the ratios against the goals of issue 6, and of issue 12 (goals_issue12:
  each target as a ratio of two rows of the same run).

Measuring more cores: on a machine with N cores run
``bench/run.py --threads 1,2,4,...,N`` (each count is a subprocess with
POCL_MAX_PTHREAD_COUNT set; PoCL's default is the number of hardware
threads). The machine here is shared: bench.json records the load average
before and after the run, and every number is a median of repeats.
"""
from __future__ import annotations

import argparse
import datetime
import itertools
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import flow_hs  # noqa: E402
import flowmotion  # noqa: E402
from flowmotion.io import atomic_write  # noqa: E402
from flowmotion.viz import save_figure  # noqa: E402
import numpy_impl  # noqa: E402

SIZES = [(320, 240), (640, 480), (1280, 720), (1920, 1080)]
SUBSPACE = [m for m in flowmotion.METHODS if m.startswith("subspace")]
GENERAL = ["bh-general", "bh-ml2", "subspace-biased", "subspace-whitened", "subspace-optimized"]
SINGLE_PASS = ["bh-translation", "bh-rotation", "subspace-biased", "subspace-whitened"]
T_TRUE = np.array([0.45, -0.25, 0.86]) / np.linalg.norm([0.45, -0.25, 0.86])
OMEGA_TRUE = np.array([0.002, -0.001, 0.003])
SPEED = 0.05        # |T| in depth units per frame (depth in [2, 10])
NOISE_PX = 0.1      # flow noise std, pixels
FOV = 60.0
TOL_T_RAD = 1e-4    # numpy vs library: angle between the T's
TOL_OMEGA = 1e-6    # numpy vs library: max |Omega difference|, rad/frame
# the methods also timed without their covariance and the pixel check
FAST_METHODS = ("bh-translation", "bh-rotation", "bh-general", "bh-ml2", "subspace-biased",
                "subspace-whitened")
# robust rows (issue 12's goal "robust vs the same method plain"): each loss on
# these methods, single calls, at the sizes up to ROBUST_MAX_PIXELS
ROBUST_METHODS = ("bh-translation", "bh-general", "bh-ml2", "subspace-whitened")
ROBUST_LOSSES = ("tukey", "cauchy", "huber")
ROBUST_MAX_PIXELS = 640 * 480
BATCH_BYTES = 256 << 20   # at most this much flow in one batched block
BATCH_SECONDS = 0.25      # a batched call should take about this long
BATCH_MAX = 100
HOT_MAX_MS = 20.0          # also time the same field repeated below this


# ---------------------------------------------------------------- scenes --
def rodrigues(w):
    """The rotation matrix exp([w]x)."""
    w = np.asarray(w, dtype=np.float64)
    th = float(np.linalg.norm(w))
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-15:
        return np.eye(3) + K
    K /= th
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)


def scene(w, h, cam, rng, finite=False, noise=NOISE_PX):
    """Flow (H, W, 2) float32 of the bench's general motion with random depth.
    Instantaneous: the motion-field model u = (1/Z) A T + B Omega ([BH] eq. 8,
    [EB] eq. 1). Finite: the points Z (x, y, 1) moved by X2 = R X1 + t with
    R = Rodrigues(-Omega), t = -T (the README's OpenCV convention) and
    reprojected, flow = p2 - p1."""
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x, y = (cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy
    Z = rng.uniform(2.0, 10.0, (h, w))
    T = SPEED * T_TRUE
    A, B, C = OMEGA_TRUE
    if finite:
        X1 = np.stack([x * Z, y * Z, Z])
        X2 = np.einsum("ij,jhw->ihw", rodrigues(-OMEGA_TRUE), X1) - T[:, None, None]
        u = (X2[0] / X2[2] - x) * cam.fx
        v = (X2[1] / X2[2] - y) * cam.fy
    else:
        u = ((-T[0] + x * T[2]) / Z + A * x * y - B * (1 + x * x) + C * y) * cam.fx
        v = ((-T[1] + y * T[2]) / Z + A * (1 + y * y) - B * x * y - C * x) * cam.fy
    f = np.stack([u, v], axis=-1)
    if noise > 0:
        f += rng.normal(0.0, noise, f.shape)
    return f.astype(np.float32)


def angle_deg(a, b):
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b)))))


# ---------------------------------------------------------------- timing --
def stats(ts_s):
    ms = np.asarray(ts_s, dtype=np.float64) * 1e3
    q1, med, q3 = np.percentile(ms, [25, 50, 75])
    return {"median_ms": float(med), "q1_ms": float(q1), "q3_ms": float(q3),
            "min_ms": float(ms.min()), "n": int(ms.size)}


def measure(fn, budget, warm=True, min_reps=3, max_reps=200):
    """Median and quartiles of fn's wall time: one warm-up call (PoCL
    compiles a kernel's work-group function on its first launch), then
    repeats until both min_reps calls and `budget` seconds are done."""
    if warm:
        fn()
    ts = []
    start = time.perf_counter()
    while len(ts) < max_reps:
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
        if len(ts) >= min_reps and time.perf_counter() - start >= budget:
            break
    return stats(ts)


def measure_rounds(fns, budget, min_reps=5, max_reps=200):
    """The functions timed round-robin (f0, f1, ..., f0, f1, ...) after one
    warm-up call each, so that a drifting machine load affects all alike;
    returns the list of per-round times of each (seconds)."""
    for fn in fns:
        fn()
    ts = [[] for _ in fns]
    start = time.perf_counter()
    while len(ts[0]) < max_reps:
        for fn, t in zip(fns, ts):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
        if len(ts[0]) >= min_reps and time.perf_counter() - start >= budget:
            break
    return ts


def measure_pair(fa, fb, budget, min_reps=5, max_reps=200):
    """fa and fb timed alternately: their stats and those of the per-round
    difference a - b."""
    ta, tb = measure_rounds([fa, fb], budget, min_reps, max_reps)
    return stats(ta), stats(tb), stats(np.subtract(ta, tb))


def per_field(st, n):
    return {k: (v / n if k.endswith("_ms") else v) for k, v in st.items()}


# --------------------------------------------------------------- machine --
def machine_info(device_name, pocl_version):
    model = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    info = {
        "cpu_model": model, "logical_cpus": os.cpu_count(), "cpus_available": affinity,
        "machine": platform.machine(), "kernel": platform.release(),
        "python": platform.python_version(), "numpy": np.__version__,
        "flowmotion": getattr(flowmotion, "__version__", "?"),
        "flowmotion_path": os.path.dirname(flowmotion.__file__),
        "opencl_device": device_name, "pocl_version": pocl_version,
        "pocl_threads_env": os.environ.get("POCL_MAX_PTHREAD_COUNT"),
    }
    try:
        info["git_commit"] = subprocess.run(["git", "-C", REPO, "rev-parse", "--short", "HEAD"],
                                            capture_output=True, text=True,
                                            timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", REPO, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        info["git_dirty"] = bool(dirty)
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        import cv2
        info["opencv"] = cv2.__version__
    except ImportError:
        info["opencv"] = None
    return info


def loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


# ------------------------------------------------------------- bandwidth --
def bandwidth_binary(explicit, log):
    """fm_bandwidth: the given path, else bench/bandwidth.c compiled with cc
    into a temporary directory, else the CMake build's copy."""
    if explicit:
        if not os.access(explicit, os.X_OK):
            raise SystemExit(f"--bandwidth-bin {explicit} is not an executable file")
        return explicit, None
    src = os.path.join(HERE, "bandwidth.c")
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc:
        tmp = tempfile.mkdtemp(prefix="fm_bw_")
        exe = os.path.join(tmp, "fm_bandwidth")
        r = subprocess.run([cc, "-O2", "-std=c11", src, "-o", exe, "-lOpenCL", "-lm"],
                           capture_output=True, text=True)
        if r.returncode == 0:
            return exe, tmp
        log(f"  (compiling bench/bandwidth.c failed: {r.stderr.strip()[:300]})")
        shutil.rmtree(tmp, ignore_errors=True)
    for cand in (os.path.join(REPO, "build", "fm_bandwidth"),):
        if os.access(cand, os.X_OK):
            return cand, None
    return None, None


def run_bandwidth(exe, w, h, repeats, fields, env=None):
    r = subprocess.run([exe, str(w), str(h), str(repeats), str(fields)], capture_output=True,
                       text=True, env=env, timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"fm_bandwidth {w}x{h} failed ({r.returncode}): {r.stderr.strip()}")
    d = json.loads(r.stdout)
    out = {k: d[k] for k in d if k != "times_ms"}
    out["stats"] = {k: stats(np.asarray(v) * 1e-3) for k, v in d["times_ms"].items()}
    out["stats"]["read_batch_per_field"] = per_field(out["stats"]["read_batch"], d["fields"])
    # the bound: the fastest way measured to stream the field once through a
    # kernel on the caller's memory, end to end (wrap, launch, read back)
    out["bound_ms"] = min(out["stats"][k]["median_ms"]
                          for k in ("read_wrap_l1", "read_wrap_l2", "read_wrap_auto"))
    # the same for a field that is not in the caches (cycling through FIELDS)
    out["stream_ms"] = out["stats"]["read_cycle"]["median_ms"]
    out["batch_ms"] = min(per_field(out["stats"][k], d["fields"])["median_ms"]
                          for k in ("read_batch", "read_batch_auto"))
    return out


# ------------------------------------------------------------- the runs --
def batch_cap(nbytes):
    """Fields in the bench's block of one size (at most BATCH_BYTES)."""
    return max(1, min(BATCH_MAX, BATCH_BYTES // nbytes))


def batch_size(t_single_ms, nbytes):
    cap = batch_cap(nbytes)
    n = int(BATCH_SECONDS * 1e3 / max(t_single_ms, 1e-3))
    return max(2, min(cap, n)) if cap >= 2 else 1


def c_level(plan, flow, block, budget):
    """bh-translation through cffi without the Python wrapper (no Motion
    objects, no argument checks), timed alternately with the Python call on
    the same input: what the Python layer costs per call and per field."""
    from flowmotion._core import ffi, lib, _method_id
    mid = _method_id("bh-translation")
    out = ffi.new("fm_motion[]", block.shape[0])
    done = ffi.new("size_t *")
    fp = ffi.cast("const float *", ffi.from_buffer(flow))
    bp = ffi.cast("const float *", ffi.from_buffer(block))
    ptr = plan._live()
    nmax = block.shape[0]

    def one():
        if lib.fm_plan_estimate(ptr, mid, fp, ffi.NULL, out) != lib.FM_OK:
            raise RuntimeError("fm_plan_estimate failed")

    def many(n):
        if lib.fm_plan_estimate_batch(ptr, mid, bp, n, 0, ffi.NULL, 0, out,
                                      done) != lib.FM_OK:
            raise RuntimeError("fm_plan_estimate_batch failed")

    py1, c1, d1 = measure_pair(lambda: plan.estimate(flow, "bh-translation"), one, budget / 2)
    pyn, cn, dn = measure_pair(lambda: plan.estimate_many(block, "bh-translation"),
                               lambda: many(nmax), budget / 2)
    res = {"py_single_bh_translation": py1, "c_single_bh_translation": c1,
           "py_overhead_single": d1,
           "py_batch_bh_translation": per_field(pyn, nmax),
           "c_batch_bh_translation": per_field(cn, nmax),
           "py_overhead_batch": per_field(dn, nmax), "c_batch_n": int(nmax)}
    # the C batch call's cost per field against the batch size
    res["c_batch_curve"] = [[n, per_field(measure(lambda: many(n), budget / 4), n)["median_ms"]]
                            for n in (1, 3, 10, 30, 100) if n <= nmax]
    return res


def bench_size(ctx, w, h, args, methods_s8, methods_s1, log):
    cam = flowmotion.Camera.from_fov(w, h, FOV)
    rng = np.random.default_rng(1000 + w)
    flow = scene(w, h, cam, rng)
    nbytes = flow.nbytes
    nmax = batch_cap(nbytes)
    block = np.empty((nmax,) + flow.shape, np.float32)
    for i in range(nmax):
        block[i] = flow + rng.normal(0.0, NOISE_PX, flow.shape).astype(np.float32)
    res = {"size": f"{w}x{h}", "width": w, "height": h, "pixels": w * h, "bytes": nbytes,
           "camera": [cam.fx, cam.fy, cam.cx, cam.cy], "rows": [], "numpy": [],
           "components": {}}
    budget = args.budget
    # "8 fast": the same S = 8 plan without the covariance and the pixel
    # check (plan options covariance=False, pixel_check=False), the
    # kernel-bound figures of the estimate alone (issue 12's goals)
    configs = [("8", {}, methods_s8),
               ("8 fast", {"covariance": False, "pixel_check": False},
                [m for m in methods_s8 if m in FAST_METHODS]),
               ("1", {"spacing": 1}, methods_s1),
               ("1 sep", {"spacing": 1, "separable": True},
                [m for m in methods_s1 if m == "subspace-biased"])]
    plans = {}
    lib_result = {}
    for label, opts, methods in configs:
        if not methods:
            continue
        plan = ctx.plan(w, h, cam, **opts)
        plans[label] = plan
        for m in methods:
            row = {"method": m, "S": label}
            try:
                one = plan.estimate(flow, m)      # also the warm-up
                lib_result[(label, m)] = one
                # single: one field per call, cycling through the block's
                # distinct fields (a video streaming through, the same
                # memory regime as the batched call)
                cyc = itertools.cycle(range(nmax))
                row["single"] = measure(lambda: plan.estimate(block[next(cyc)], m), budget,
                                        warm=False)
                if row["single"]["median_ms"] < HOT_MAX_MS:
                    # the same field again and again: cache-resident when it fits
                    row["single_hot"] = measure(lambda: plan.estimate(flow, m), budget / 2,
                                                warm=False)
                n = min(batch_size(row["single"]["median_ms"], nbytes), nmax)
                sub = block[:n]
                many = plan.estimate_many(sub, m)
                first = plan.estimate(sub[0], m)
                row["batch_n"] = n
                row["batch_equals_single"] = bool(np.array_equal(many[0].T, first.T) and
                                                  np.array_equal(many[0].omega, first.omega))
                st = measure(lambda: plan.estimate_many(sub, m), budget, warm=False)
                row["batched_call"] = st
                row["batched"] = per_field(st, n)
                row["iterations"] = int(one.iterations)
                row["T_error_deg"] = angle_deg(one.T, T_TRUE) if one.has_translation else None
            except Exception as exc:  # a failing method is reported, not fatal
                row["error"] = f"{type(exc).__name__}: {exc}"
            res["rows"].append(row)
            s = row.get("single", {}).get("median_ms")
            b = row.get("batched", {}).get("median_ms")
            log(f"  {w}x{h} S={label:5s} {m:20s} single {s if s is None else round(s, 3)} ms"
                f"  batched {b if b is None else round(b, 3)} ms/field"
                + (f"  ERROR {row['error']}" if "error" in row else ""))

    # robust (IRLS) rows: the same plan, flow and fields as "8", single calls
    # only (issue 12: robust within 5x of the same method plain)
    p8 = plans.get("8")
    if p8 is not None and w * h <= ROBUST_MAX_PIXELS and not args.quick:
        for m in [m for m in ROBUST_METHODS if m in methods_s8]:
            for loss in ROBUST_LOSSES:
                row = {"method": m, "S": f"8 robust {loss}"}
                try:
                    one = p8.estimate(flow, m, robust=loss)      # also the warm-up
                    cyc = itertools.cycle(range(nmax))
                    row["single"] = measure(lambda: p8.estimate(block[next(cyc)], m,
                                                                robust=loss),
                                            budget, warm=False)
                    row["iterations"] = int(one.iterations)
                    row["T_error_deg"] = (angle_deg(one.T, T_TRUE) if one.has_translation
                                          else None)
                except Exception as exc:  # reported, not fatal
                    row["error"] = f"{type(exc).__name__}: {exc}"
                res["rows"].append(row)
                t = row.get("single", {}).get("median_ms")
                log(f"  {w}x{h} S=8 robust {loss:6s} {m:20s} single "
                    f"{t if t is None else round(t, 3)} ms"
                    + (f"  ERROR {row['error']}" if "error" in row else ""))

    # components of the passes (for the goals' explanations), on the same
    # field repeated: the full moments pass (Plan.moments), the given-T pass
    # of [EB] eq. 14 (Plan.rotation_given), and the C calls without the
    # Python wrapper (cffi straight to fm_plan_estimate / _batch)
    if p8 is not None:
        comp = res["components"]
        try:
            T_lib = lib_result.get(("8", "subspace-biased"))
            Tv = T_lib.T if T_lib is not None else T_TRUE
            fns = [lambda: p8.moments(flow), lambda: p8.rotation_given(flow, Tv)]
            if T_lib is not None:
                fns.append(lambda: p8.estimate(flow, "subspace-biased"))
            ts = measure_rounds(fns, budget)
            comp["moments_full"], comp["given_t"] = stats(ts[0]), stats(ts[1])
            if T_lib is not None:
                # subspace-biased = moments + constraints + given-T (+ host solves):
                # the constraint pass by difference, round by round
                comp["subspace_biased"] = stats(ts[2])
                comp["constraints_by_difference"] = stats(
                    np.asarray(ts[2]) - np.asarray(ts[0]) - np.asarray(ts[1]))
            comp.update(c_level(p8, flow, block, budget))
        except Exception as exc:
            comp["error"] = f"{type(exc).__name__}: {exc}"

    # numpy implementations, same inputs, checked against the library
    if not args.no_numpy:
        np_cfgs = [("bh-translation", "8", {}), ("bh-rotation", "8", {}),
                   ("subspace-biased", "8", {}), ("subspace-biased", "1", {"spacing": 1}),
                   ("subspace-biased", "1 sep", {"spacing": 1, "separable": True})]
        for m, label, opts in np_cfgs:
            if (label, m) not in lib_result:
                continue
            npl = numpy_impl.NumpyPlan(w, h, cam, **opts)
            fn = {"bh-translation": npl.bh_translation, "bh-rotation": npl.bh_rotation,
                  "subspace-biased": npl.subspace_biased}[m]
            row = {"method": m, "S": label}
            T_np, w_np = fn(flow)
            lib = lib_result[(label, m)]
            if m != "bh-rotation":
                row["dT_rad"] = math.radians(angle_deg(T_np, lib.T))
                row["same_sign"] = bool(T_np @ lib.T > 0)
            if m != "bh-translation":
                row["dOmega"] = float(np.abs(w_np - lib.omega).max())
            row["agrees"] = (row.get("dT_rad", 0.0) <= TOL_T_RAD and row.get("same_sign", True)
                             and row.get("dOmega", 0.0) <= TOL_OMEGA)
            slow = label.startswith("1") and w * h > 1e6
            row["time"] = measure(lambda: fn(flow), budget / 2 if slow else budget, warm=False,
                                  min_reps=3)
            res["numpy"].append(row)
            log(f"  {w}x{h} numpy {m} S={label}: {row['time']['median_ms']:.2f} ms, "
                f"dT {row.get('dT_rad', 0):.2e} rad, dOmega {row.get('dOmega', 0):.2e}"
                + ("" if row["agrees"] else "  DISAGREES"))
    for plan in plans.values():
        plan.close()
    return res


def opencv_pose(cv2, p1, p2, K):
    """OpenCV's two-view pose: (T, Omega) in the library's convention,
    T = -t (unit) and Omega = -rotvec(R) (README, OpenCV's (R, t))."""
    E, _ = cv2.findEssentialMat(p1, p2, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=1.0)
    if E is None or E.shape[0] < 3:
        raise RuntimeError("findEssentialMat found no essential matrix")
    E = E[:3]
    _, R, t, _, _ = cv2.recoverPose(E, p1, p2, K, distanceThresh=1e6)
    rv, _ = cv2.Rodrigues(R)
    T = -t.ravel()
    return T / np.linalg.norm(T), -rv.ravel()


def bench_opencv(ctx, args, log):
    try:
        import cv2
    except ImportError:
        log("OpenCV: opencv-python-headless not installed, skipped")
        return {"skipped": "opencv-python-headless is not installed"}
    cv2.setRNGSeed(0)
    out = {"version": cv2.__version__, "accuracy": [], "timing": []}
    w, h = args.opencv_size
    cam = flowmotion.Camera.from_fov(w, h, FOV)
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    p1_all = np.stack([cols.ravel(), rows.ravel()], axis=1)
    plan = ctx.plan(w, h, cam)
    for kind in ("instantaneous", "finite"):
        for trial in range(args.trials):
            rng = np.random.default_rng(7000 + trial)
            flow = scene(w, h, cam, rng, finite=(kind == "finite"))
            p2_all = p1_all + flow.reshape(-1, 2).astype(np.float64)
            idx = rng.choice(w * h, 2000, replace=False)
            entries = [(f"flowmotion {m}", (lambda m=m: plan.estimate(flow, m))) for m in GENERAL]
            entries.append(("opencv MAGSAC 2000 pts",
                            lambda: opencv_pose(cv2, p1_all[idx], p2_all[idx], K)))
            if w * h <= args.opencv_all_max:
                entries.append(("opencv MAGSAC all pts",
                                lambda: opencv_pose(cv2, p1_all, p2_all, K)))
            for name, fn in entries:
                t0 = time.perf_counter()
                try:
                    r = fn()
                    dt = time.perf_counter() - t0
                    T, om = (r.T, r.omega) if hasattr(r, "T") else r
                    rec = {"kind": kind, "trial": trial, "estimator": name, "ms": dt * 1e3,
                           "T_error_deg": angle_deg(T, T_TRUE),
                           "omega_error": float(np.abs(np.asarray(om) - OMEGA_TRUE).max())}
                except Exception as exc:
                    rec = {"kind": kind, "trial": trial, "estimator": name,
                           "error": f"{type(exc).__name__}: {exc}"}
                out["accuracy"].append(rec)
    plan.close()
    # OpenCV's cost against the size, 2,000 points and (small sizes) all points
    for (sw, sh) in args.sizes:
        cam = flowmotion.Camera.from_fov(sw, sh, FOV)
        K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
        rng = np.random.default_rng(8000 + sw)
        flow = scene(sw, sh, cam, rng, finite=True)
        cols, rows = np.meshgrid(np.arange(sw, dtype=np.float64), np.arange(sh, dtype=np.float64))
        p1 = np.stack([cols.ravel(), rows.ravel()], axis=1)
        p2 = p1 + flow.reshape(-1, 2).astype(np.float64)
        idx = rng.choice(sw * sh, 2000, replace=False)
        rec = {"size": f"{sw}x{sh}", "pixels": sw * sh}
        rec["pts2000"] = measure(lambda: opencv_pose(cv2, p1[idx], p2[idx], K), args.budget)
        if sw * sh <= args.opencv_all_max:
            rec["all"] = measure(lambda: opencv_pose(cv2, p1, p2, K), 0.0, warm=False,
                                 min_reps=3 if not args.quick else 1)
        out["timing"].append(rec)
        log(f"  OpenCV {sw}x{sh}: 2000 pts {rec['pts2000']['median_ms']:.1f} ms"
            + (f", all {rec['all']['median_ms']:.0f} ms" if "all" in rec else ""))
    return out


THREAD_CHILD_SIZES = {"big": (1280, 720), "dense": (640, 480), "batch": (320, 240)}


def thread_child(args):
    """Runs in a subprocess with POCL_MAX_PTHREAD_COUNT set: a fixed subset,
    printed as JSON."""
    ctx = flowmotion.Context()
    out = {"device": ctx.device_name, "rows": []}
    budget = args.budget
    w, h = THREAD_CHILD_SIZES["big"]
    cam = flowmotion.Camera.from_fov(w, h, FOV)
    flow = scene(w, h, cam, np.random.default_rng(5))
    with ctx.plan(w, h, cam) as plan:
        for m in ("bh-translation", "bh-rotation", "bh-general", "subspace-biased"):
            plan.estimate(flow, m)
            out["rows"].append({"what": f"{m} S=8 {w}x{h}",
                                "stats": measure(lambda: plan.estimate(flow, m), budget,
                                                 warm=False)})
    w, h = THREAD_CHILD_SIZES["dense"]
    cam = flowmotion.Camera.from_fov(w, h, FOV)
    flow = scene(w, h, cam, np.random.default_rng(6))
    with ctx.plan(w, h, cam, spacing=1) as plan:
        plan.estimate(flow, "subspace-biased")
        out["rows"].append({"what": f"subspace-biased S=1 {w}x{h}",
                            "stats": measure(lambda: plan.estimate(flow, "subspace-biased"),
                                             budget, warm=False)})
    w, h = THREAD_CHILD_SIZES["batch"]
    cam = flowmotion.Camera.from_fov(w, h, FOV)
    rng = np.random.default_rng(7)
    block = np.stack([scene(w, h, cam, rng) for _ in range(BATCH_MAX)])
    with ctx.plan(w, h, cam) as plan:
        plan.estimate_many(block, "bh-translation")
        st = measure(lambda: plan.estimate_many(block, "bh-translation"), budget, warm=False)
        out["rows"].append({"what": f"bh-translation batched x{BATCH_MAX} {w}x{h} (per field)",
                            "stats": per_field(st, BATCH_MAX)})
    ctx.close()
    print(json.dumps(out))


def bench_threads(args, bw_exe, log):
    res = []
    for n in args.threads:
        env = dict(os.environ, POCL_MAX_PTHREAD_COUNT=str(n), POCL_CPU_MAX_CU_COUNT=str(n))
        cmd = [sys.executable, os.path.abspath(__file__), "--child-threads",
               "--budget", str(args.budget)]
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        rec = {"threads": n}
        if r.returncode != 0:
            rec["error"] = r.stderr.strip()[-500:]
        else:
            rec.update(json.loads(r.stdout.strip().splitlines()[-1]))
        if bw_exe:
            w, h = THREAD_CHILD_SIZES["big"]
            try:
                bw = run_bandwidth(bw_exe, w, h, 20, 4, env=env)
                rec["rows"] = rec.get("rows", []) + [
                    {"what": f"read kernel {w}x{h} (bandwidth.c)",
                     "stats": bw["stats"]["read_wrap_l1"]}]
                rec["compute_units"] = bw["compute_units"]
            except Exception as exc:
                rec["bandwidth_error"] = str(exc)
        res.append(rec)
        log(f"  PoCL threads {n}: " + ", ".join(
            f"{row['what'].split(' ')[0]} {row['stats']['median_ms']:.2f}"
            for row in rec.get("rows", [])))
    return res


def kernel_timing_child(args):
    """Runs in a subprocess with POCL_DEBUG=timing: PoCL prints each command's
    duration to stderr as it completes; a marker line after every call lets
    the parent split them per call."""
    ctx = flowmotion.Context()
    cases = []
    w, h = 1920, 1080
    cam = flowmotion.Camera.from_fov(w, h, FOV)
    flow = scene(w, h, cam, np.random.default_rng(11))
    plan = ctx.plan(w, h, cam)
    for m in ("bh-translation", "bh-rotation", "subspace-biased"):
        cases.append((f"{m} {w}x{h}", lambda m=m: plan.estimate(flow, m)))
    w2, h2 = 320, 240
    cam2 = flowmotion.Camera.from_fov(w2, h2, FOV)
    rng = np.random.default_rng(12)
    block = np.stack([scene(w2, h2, cam2, rng) for _ in range(BATCH_MAX)])
    plan2 = ctx.plan(w2, h2, cam2)
    cases.append((f"bh-translation {w2}x{h2}",
                  lambda: plan2.estimate(block[0], "bh-translation")))
    for n in (10, BATCH_MAX):
        cases.append((f"bh-translation {w2}x{h2} batch of {n}",
                      lambda n=n: plan2.estimate_many(block[:n], "bh-translation")))
    for name, fn in cases:
        fn()   # warm-up
        time.sleep(0.01)
        print("@@warm-up", file=sys.stderr, flush=True)
        for _ in range(3):
            sys.stderr.flush()
            t0 = time.perf_counter()
            fn()
            dt = time.perf_counter() - t0
            time.sleep(0.01)   # PoCL prints a finished kernel's line from its worker thread
            sys.stderr.flush()
            print(f"@@call {name}|{dt * 1e3:.6f}", file=sys.stderr, flush=True)
    plan.close()
    plan2.close()
    ctx.close()


_TIMING_RE = re.compile(r"TIMING \|\s+>>>\s+([0-9.]+)\s+(ns|us|ms|s)\s+(.+?)\s*$")


def bench_kernel_timing(log):
    """PoCL's own command timings (POCL_DEBUG=timing) for a few calls: the
    kernel and read-back time inside each end-to-end call."""
    env = dict(os.environ, POCL_DEBUG="timing")
    r = subprocess.run([sys.executable, os.path.abspath(__file__), "--child-kernel-timing"],
                       capture_output=True, text=True, env=env, timeout=600)
    if r.returncode != 0:
        return {"error": r.stderr.strip()[-500:]}
    scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}
    calls, pending = {}, []
    for line in r.stderr.splitlines():
        m = _TIMING_RE.search(line)
        if m:
            pending.append((m.group(3).strip(), float(m.group(1)) * scale[m.group(2)]))
            continue
        if line.startswith("@@warm-up"):
            pending = []
        elif line.startswith("@@call "):
            name, ms = line[7:].rsplit("|", 1)
            calls.setdefault(name, []).append({"call_ms": float(ms), "commands": pending})
            pending = []
    out = []
    for name, reps in calls.items():
        kern = [sum(t for k, t in rep["commands"] if k.startswith("NDRange")) for rep in reps]
        other = [sum(t for k, t in rep["commands"] if not k.startswith("NDRange"))
                 for rep in reps]
        kl = [[t for k, t in rep["commands"] if k.startswith("NDRange")] for rep in reps]
        nk = min(len(x) for x in kl)
        per_kernel = [float(np.median([x[i] for x in kl])) for i in range(nk)]
        out.append({"call": name, "call_ms": float(np.median([x["call_ms"] for x in reps])),
                    "kernels_ms": float(np.median(kern)), "other_commands_ms":
                    float(np.median(other)), "per_kernel_ms": per_kernel,
                    "n_kernels": len(per_kernel)})
        log(f"  PoCL timing {name}: call {out[-1]['call_ms']:.3f} ms, kernels "
            f"{out[-1]['kernels_ms']:.3f} ms ({', '.join(f'{k:.3f}' for k in per_kernel)})")
    return {"calls": out}


CTX_SNIPPET = r"""
import json, time
t0 = time.perf_counter()
import flowmotion
t1 = time.perf_counter()
ctx = flowmotion.Context()
t2 = time.perf_counter()
ctx.close()
print(json.dumps({"import_ms": 1e3 * (t1 - t0), "context_ms": 1e3 * (t2 - t1)}))
"""


def bench_context(args, log):
    """Context creation in fresh processes: warm PoCL kernel cache (the
    default cache, filled by this run) and cold (an empty POCL_CACHE_DIR)."""
    out = {}
    warm = []
    for _ in range(args.ctx_repeats):
        r = subprocess.run([sys.executable, "-c", CTX_SNIPPET], capture_output=True, text=True,
                           timeout=300)
        if r.returncode != 0:
            return {"error": r.stderr.strip()[-500:]}
        warm.append(json.loads(r.stdout.strip().splitlines()[-1]))
    out["warm"] = stats([d["context_ms"] * 1e-3 for d in warm])
    out["import"] = stats([d["import_ms"] * 1e-3 for d in warm])
    t0 = time.perf_counter()
    flowmotion.Context().close()
    out["in_process_ms"] = 1e3 * (time.perf_counter() - t0)
    if not args.quick:
        tmp = tempfile.mkdtemp(prefix="fm_pocl_cold_")
        try:
            env = dict(os.environ, POCL_CACHE_DIR=tmp)
            r = subprocess.run([sys.executable, "-c", CTX_SNIPPET], capture_output=True,
                               text=True, env=env, timeout=600)
            if r.returncode == 0:
                out["cold_ms"] = json.loads(r.stdout.strip().splitlines()[-1])["context_ms"]
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    log(f"  context: warm {out['warm']['median_ms']:.0f} ms (median of {out['warm']['n']}), "
        f"cold {out.get('cold_ms', float('nan')):.0f} ms, in-process {out['in_process_ms']:.0f} ms")
    return out


# ---------------------------------------------------------------- analysis --
def fit_scaling(sizes_res):
    """Per (method, S, mode): t = a + b * pixels by least squares, R^2, and
    the exponent of t ~ pixels^p from a log-log fit."""
    series = {}
    for sr in sizes_res:
        for row in sr["rows"]:
            if "single" not in row:
                continue
            for mode in ("single", "batched"):
                if mode in row:  # the robust rows are single calls only
                    series.setdefault((row["method"], row["S"], mode), []).append(
                        (sr["pixels"], row[mode]["median_ms"]))
        for row in sr["numpy"]:
            series.setdefault((f"numpy {row['method']}", row["S"], "single"), []).append(
                (sr["pixels"], row["time"]["median_ms"]))
    out = []
    for (m, S, mode), pts in series.items():
        if len(pts) < 3:
            continue
        P = np.array([p for p, _ in pts], float)
        t = np.array([v for _, v in pts], float)
        X = np.stack([np.ones_like(P), P], 1)
        (a, b), *_ = np.linalg.lstsq(X, t, rcond=None)
        pred = X @ np.array([a, b])
        r2 = 1 - np.sum((t - pred) ** 2) / max(np.sum((t - t.mean()) ** 2), 1e-300)
        p = np.polyfit(np.log(P), np.log(t), 1)[0]
        out.append({"method": m, "S": S, "mode": mode, "intercept_ms": float(a),
                    "ns_per_pixel": float(b * 1e6), "r2": float(r2), "loglog_exponent": float(p),
                    "points": [[int(a_), float(b_)] for a_, b_ in pts]})
    return out


def find_row(sr, method, S="8"):
    for row in sr["rows"]:
        if row["method"] == method and row["S"] == S and "single" in row:
            return row
    return None


def find_numpy(sr, method, S="8"):
    for row in sr["numpy"]:
        if row["method"] == method and row["S"] == S:
            return row
    return None


def goals(result):
    """The goals of issue 6 with the measured ratios."""
    g = []
    by = {sr["size"]: sr for sr in result["sizes"]}
    big = by.get("1920x1080")
    bw = {b["size"]: b for b in result.get("bandwidth", []) if "bound_ms" in b}
    ktime = {k["call"]: k for k in result.get("kernel_timing", {}).get("calls", [])}
    if big is not None:
        comp = big.get("components", {})
        for m, S in [(m, S) for S in ("8", "8 fast") for m in SINGLE_PASS]:
            row = find_row(big, m, S)
            if row is None:
                continue
            off = " (covariance, pixel check off)" if S == "8 fast" else ""
            t = row["single"]["median_ms"]
            why = ""
            if m.startswith("subspace") and "constraints_by_difference" in comp:
                tm, tg = comp["moments_full"]["median_ms"], comp["given_t"]["median_ms"]
                why = (f"3 passes (same field, timed in turn): subspace-biased "
                       f"{comp['subspace_biased']['median_ms']:.2f} ms = full moments {tm:.2f} ms"
                       f" + constraints {comp['constraints_by_difference']['median_ms']:.2f} ms + "
                       f"given-T (Omega, eq. 14, double) {tg:.2f} ms")
            elif m == "bh-rotation" and "moments_full" in comp:
                why = f"full moments pass (41 sums) {comp['moments_full']['median_ms']:.2f} ms"
            b = bw.get("1920x1080")
            if b:
                ratio = t / b["stream_ms"]
                detail = (f"{t:.2f} ms vs read {b['stream_ms']:.2f} ms (fields cycled, not "
                          "cache-resident)")
                if "single_hot" in row:
                    detail += (f"; same field repeated {row['single_hot']['median_ms']:.2f} ms vs "
                               f"read {b['bound_ms']:.2f} ms = "
                               f"{row['single_hot']['median_ms'] / b['bound_ms']:.2f}x")
                if m == "bh-translation" and "c_single_bh_translation" in comp:
                    detail += (f"; C call alone (no Python) "
                               f"{comp['c_single_bh_translation']['median_ms']:.2f} ms")
                k = ktime.get(f"{m} 1920x1080")
                if k:
                    detail += (f"; PoCL kernel time {k['kernels_ms']:.2f} ms ("
                               + ", ".join(f"{v:.2f}" for v in k["per_kernel_ms"]) + ")")
                if why:
                    detail += f"; {why}"
                g.append({"goal": f"{m} S=8 1080p within 1.5x of the read kernel{off}",
                          "target": "<= 1.5", "measured": ratio, "met": ratio <= 1.5,
                          "detail": detail})
            npm = "bh-translation" if m == "bh-translation" else (
                "bh-rotation" if m == "bh-rotation" else "subspace-biased")
            nrow = find_numpy(big, npm)
            if nrow is not None:
                target = 12 if m.startswith("bh") else 50
                ratio = nrow["time"]["median_ms"] / t
                g.append({"goal": f"{m} S=8 1080p vs numpy {npm}{off}",
                          "target": f">= {target}x",
                          "measured": ratio, "met": ratio >= target,
                          "detail": f"numpy {nrow['time']['median_ms']:.1f} ms vs {t:.2f} ms"})
        sep = find_row(big, "subspace-biased", "1 sep")
        full = find_row(big, "subspace-biased", "1")
        n_full = find_numpy(big, "subspace-biased", "1")
        n_sep = find_numpy(big, "subspace-biased", "1 sep")
        if sep is not None and n_full is not None:
            t = sep["single"]["median_ms"]
            ratio = n_full["time"]["median_ms"] / t
            detail = (f"numpy dense full-mask (FFT) {n_full['time']['median_ms']:.0f} ms vs "
                      f"library separable {t:.1f} ms")
            if n_sep is not None:
                detail += (f"; numpy separable {n_sep['time']['median_ms']:.0f} ms = "
                           f"{n_sep['time']['median_ms'] / t:.1f}x")
            if full is not None:
                detail += (f"; library full 7x7 {full['single']['median_ms']:.1f} ms = "
                           f"{n_full['time']['median_ms'] / full['single']['median_ms']:.1f}x")
            g.append({"goal": "dense subspace-biased S=1 1080p (separable) vs numpy",
                      "target": ">= 300x", "measured": ratio, "met": ratio >= 300,
                      "detail": detail})
    for sr in result["sizes"]:
        base = find_row(sr, "subspace-biased")
        if base is None:
            continue
        for m in ("subspace-optimized", "bh-general"):
            row = find_row(sr, m)
            if row is None:
                continue
            ratio = row["single"]["median_ms"] / base["single"]["median_ms"]
            g.append({"goal": f"{m} at {sr['size']} vs subspace-biased", "target": "<= 5x",
                      "measured": ratio, "met": ratio <= 5,
                      "detail": f"{row['single']['median_ms']:.2f} ms vs "
                                f"{base['single']['median_ms']:.2f} ms; "
                                f"{row.get('iterations', '?')} iterations"})
    small = by.get("320x240")
    for S in ("8", "8 fast"):
        row = find_row(small, "bh-translation", S) if small is not None else None
        off = " (covariance off)" if S == "8 fast" else ""
        if row is not None and "batched" in row:
            fps = 1e3 / row["batched"]["median_ms"]
            detail = (f"{row['batch_n']} fields per call, {row['batched']['median_ms'] * 1e3:.1f}"
                      f" us/field; single {1e3 / row['single']['median_ms']:.0f} fields/s")
            comp = small.get("components", {})
            if "c_batch_bh_translation" in comp:
                detail += (f"; the C batch call alone "
                           f"{comp['c_batch_bh_translation']['median_ms'] * 1e3:.1f} us/field, "
                           f"the Python layer "
                           f"{comp['py_overhead_batch']['median_ms'] * 1e3:.1f} us/field")
            k = ktime.get(f"bh-translation 320x240 batch of {BATCH_MAX}")
            if k:
                detail += (f"; PoCL kernel time {k['kernels_ms'] * 1e3 / BATCH_MAX:.1f} us/field, "
                           f"call {k['call_ms'] * 1e3 / BATCH_MAX:.1f} us/field")
            b = bw.get("320x240")
            if b:
                detail += (f"; read kernel over the same block {b['batch_ms'] * 1e3:.1f} "
                           f"us/field ({1e3 / b['batch_ms']:.0f} fields/s), one enqueue "
                           f"{b['stats']['empty_launch']['median_ms'] * 1e3:.0f} us")
            g.append({"goal": f"batched 320x240 bh-translation{off}",
                      "target": ">= 20000 fields/s",
                      "measured": fps, "met": fps >= 20000, "detail": detail})
    c = result.get("context", {})
    if "warm" in c:
        t = c["warm"]["median_ms"]
        g.append({"goal": "context creation, warm kernel cache", "target": "< 150 ms",
                  "measured": t, "met": t < 150,
                  "detail": f"fresh process, median of {c['warm']['n']}; cold cache "
                            + (f"{c['cold_ms']:.0f} ms" if "cold_ms" in c else "not measured")
                            + f"; in-process "
                            f"{c.get('in_process_ms', float('nan')):.0f} ms"})
    return g


def goals_issue12(result):
    """The targets of issue 12, each as measured in this run (a ratio of two
    rows of the same run, or a rate): goal, target, measured, met, detail."""
    g = []
    by = {sr["size"]: sr for sr in result["sizes"]}
    bw = {b["size"]: b for b in result.get("bandwidth", []) if "bound_ms" in b}

    def ms(sr, m, S="8"):
        row = find_row(sr, m, S) if sr is not None else None
        return row["single"]["median_ms"] if row and "single" in row else None

    def add(goal, target, measured, met, detail):
        g.append({"goal": goal, "target": target, "measured": measured, "met": bool(met),
                  "detail": detail})

    big, vga, small = by.get("1920x1080"), by.get("640x480"), by.get("320x240")
    b = bw.get("1920x1080")
    if big is not None and b:
        read = b["bound_ms"]  # the read kernel over the same field repeated
        for S, what in (("8 fast", "covariance, pixel check off"), ("8", "default plan")):
            for m in ("subspace-biased", "subspace-whitened"):
                t = ms(big, m, S)
                if t is not None:
                    add(f"{m} S=8 1080p vs the read kernel ({what})", "<= 2.5x", t / read,
                        t / read <= 2.5, f"{t:.2f} ms vs read {read:.3f} ms (same field)")
        for S, what in (("1", "full 7x7 mask"), ("1 sep", "separable mask")):
            t = ms(big, "subspace-biased", S)
            if t is not None:
                add(f"dense subspace-biased S=1 1080p vs the read kernel ({what})", "<= 6x",
                    t / read, t / read <= 6, f"{t:.1f} ms vs read {read:.3f} ms")
        nrow = find_numpy(big, "subspace-biased")
        t = ms(big, "subspace-biased", "8 fast")
        if nrow is not None and t is not None:
            r = nrow["time"]["median_ms"] / t
            add("subspace-biased S=8 1080p vs numpy (covariance, pixel check off)", ">= 50x",
                r, r >= 50, f"numpy {nrow['time']['median_ms']:.1f} ms vs {t:.2f} ms")
    for sr in (big, vga):
        if sr is None:
            continue
        t, base = ms(sr, "subspace-optimized"), ms(sr, "subspace-biased")
        if t is not None and base:
            add(f"subspace-optimized vs subspace-biased, {sr['size']}", "<= 3x", t / base,
                t / base <= 3, f"{t:.2f} vs {base:.2f} ms")
    if vga is not None:
        for S, what in (("8", "default plan"), ("8 fast", "covariance off")):
            t, base = ms(vga, "bh-ml2", S), ms(vga, "bh-general", S)
            if t is not None and base:
                add(f"bh-ml2 vs bh-general, 640x480 ({what})", "<= 3x", t / base,
                    t / base <= 3, f"{t:.2f} vs {base:.2f} ms")
        for m in ROBUST_METHODS:
            base = ms(vga, m)
            for loss in ROBUST_LOSSES:
                t = ms(vga, m, f"8 robust {loss}")
                if t is not None and base:
                    add(f"robust {loss} {m} vs plain, 640x480", "<= 5x", t / base,
                        t / base <= 5, f"{t:.2f} vs {base:.2f} ms")
    for sr in (vga, small):
        if sr is None:
            continue
        t, base = ms(sr, "auto"), ms(sr, "subspace-biased")
        if t is not None and base:
            add(f"auto vs subspace-biased, {sr['size']}", "<= 5x", t / base, t / base <= 5,
                f"{t:.1f} vs {base:.2f} ms")
    row = find_row(small, "bh-translation", "8 fast") if small is not None else None
    if row is not None and "batched" in row:
        fps = 1e3 / row["batched"]["median_ms"]
        add("batched 320x240 bh-translation (covariance off)", ">= 30000 fields/s", fps,
            fps >= 30000, f"{row['batch_n']} fields per call")
    hs = {(r["scene"], r["method"]): r for r in result.get("flow_hs", {}).get("rows", [])
          if r.get("size") == "640x480"}
    pairs = [(sc, hs[(sc, "horn_schunck defaults")], hs[(sc, "OpenCV DIS medium")])
             for sc in sorted({sc for sc, _ in hs})
             if (sc, "horn_schunck defaults") in hs and (sc, "OpenCV DIS medium") in hs]
    if pairs:
        r = max(a["ms"] / d["ms"] for _, a, d in pairs)
        lower = all(a["error"] <= d["error"] for _, a, d in pairs)
        add("Horn-Schunck 640x480 vs OpenCV DIS medium (time, at lower end-point error)",
            "<= 1x", r, r <= 1 and lower,
            "; ".join(f"{sc}: {a['ms']:.0f} vs {d['ms']:.0f} ms, {a['error']:.2f} vs "
                      f"{d['error']:.2f} px" for sc, a, d in pairs))
    return g


# ---------------------------------------------------------------- output --
def fmt_ms(st):
    if not st:
        return "-"
    return f"{st['median_ms']:.3g} ({st['q1_ms']:.3g}-{st['q3_ms']:.3g})"


def fmt_fps(st):
    return "-" if not st else f"{1e3 / st['median_ms']:,.0f}"


SUMMARY_METHODS = [("bh-translation", "8"), ("bh-rotation", "8"), ("bh-general", "8"),
                   ("subspace-whitened", "8"), ("subspace-optimized", "8"),
                   ("subspace-whitened", "1")]


def summary_table(result):
    """Fields per second of a few methods at every size (single / batched),
    beside the numpy bh-translation and the read-kernel bound."""
    L = ["## Summary (fields per second, single call / batched)\n"]
    sizes = [sr["size"] for sr in result["sizes"]]
    L.append("| method | " + " | ".join(sizes) + " |")
    L.append("|" + " --- |" * (len(sizes) + 1))
    for m, S in SUMMARY_METHODS:
        cells = []
        for sr in result["sizes"]:
            row = find_row(sr, m, S)
            cells.append("-" if row is None else
                         f"{1e3 / row['single']['median_ms']:,.0f} / "
                         f"{1e3 / row['batched']['median_ms']:,.0f}")
        if any(c != "-" for c in cells):
            L.append(f"| {m}{' S=1' if S == '1' else ''} | " + " | ".join(cells) + " |")
    cells = []
    for sr in result["sizes"]:
        row = find_numpy(sr, "bh-translation")
        cells.append("-" if row is None else f"{1e3 / row['time']['median_ms']:,.0f}")
    L.append("| numpy bh-translation | " + " | ".join(cells) + " |")
    bw = {b["size"]: b for b in result.get("bandwidth", []) if "stream_ms" in b}
    L.append("| read-only kernel (bound) | " + " | ".join(
        f"{1e3 / bw[sz]['stream_ms']:,.0f} / {1e3 / bw[sz]['batch_ms']:,.0f}" if sz in bw else "-"
        for sz in sizes) + " |")
    L.append("")
    return L


def write_markdown(result, path):
    L = []
    mi = result["machine"]
    L.append("# libflowmotion benchmark\n")
    L.append(f"`{result['command']}` on {result['date']}, {result['runtime_s']:.0f} s.\n")
    L.append(f"Machine: {mi['cpu_model']}, {mi['logical_cpus']} logical CPUs "
             f"({mi['cpus_available']} available), {mi['pocl_version']}; device "
             f"{mi['opencl_device']}; Python {mi['python']}, numpy {mi['numpy']}, OpenCV "
             f"{mi.get('opencv') or 'not installed'}; flowmotion {mi['flowmotion']} "
             f"(git {mi.get('git_commit', '?')}{', uncommitted changes' if mi.get('git_dirty') else ''})."
             f" Load average before/after: {result['load_before']} / {result['load_after']} "
             "(the machine is shared; every figure is a median of repeats).\n")
    L.append(f"Inputs: general motion, T {angle_deg(T_TRUE, [0, 0, 1]):.0f} deg off-axis, "
             f"Omega = ({', '.join(f'{v:g}' for v in OMEGA_TRUE)}) rad/frame, depth uniform in [2, 10], |T| = {SPEED}, "
             f"noise {NOISE_PX} px, {FOV:.0f} deg field of view. Times: median (interquartile "
             "range) in ms per field, after one warm-up call; batched = `Plan.estimate_many` on "
             "an (N, H, W, 2) array, per field.\n")
    L.extend(summary_table(result))
    L.append("## Methods\n")
    L.append("| size | method | S | single ms | single fields/s | same field ms | batched N "
             "| batched ms/field | batched fields/s |")
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for sr in result["sizes"]:
        for row in sr["rows"]:
            if "error" in row:
                L.append(f"| {sr['size']} | {row['method']} | {row['S']} | error: "
                         f"{row['error'][:80]} | | | | | |")
                continue
            L.append(f"| {sr['size']} | {row['method']} | {row['S']} | {fmt_ms(row['single'])} "
                     f"| {fmt_fps(row['single'])} | {fmt_ms(row.get('single_hot'))} | "
                     f"{row.get('batch_n', '-')} | "
                     f"{fmt_ms(row.get('batched'))} | {fmt_fps(row.get('batched'))} |")
    L.append("\n*single*: `Plan.estimate`, one field per call, cycling through the N distinct "
             "fields of the batched block (as a video streams through; the field is not "
             "cache-resident from the previous call); *same field*: the same field again and "
             "again (cache-resident when it fits; timed for calls under "
             f"{HOT_MAX_MS:.0f} ms only). S does not affect the bh-* methods. `1 sep`: S = 1 "
             "with the separable mask.\n")
    if any(sr["numpy"] for sr in result["sizes"]):
        L.append("## numpy (bench/numpy_impl.py), same inputs\n")
        L.append(f"Check: angle between the numpy and library T <= {TOL_T_RAD:g} rad and same "
                 f"sign; max |Omega difference| <= {TOL_OMEGA:g} rad/frame.\n")
        L.append("| size | numpy implementation | S | numpy ms | library ms | library speed-up "
                 "| dT rad | dOmega rad/frame | agrees |")
        L.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for sr in result["sizes"]:
            for row in sr["numpy"]:
                lib = find_row(sr, row["method"], row["S"])
                lt = lib["single"]["median_ms"] if lib else None
                L.append(f"| {sr['size']} | {row['method']} | {row['S']} | {fmt_ms(row['time'])} "
                         f"| {lt:.3g} | {row['time']['median_ms'] / lt:.1f}x | "
                         f"{row.get('dT_rad', float('nan')):.1e} | "
                         f"{row.get('dOmega', float('nan')):.1e} | "
                         f"{'yes' if row['agrees'] else 'NO'} |")
        L.append("")
    if result.get("bandwidth"):
        L.append("## Bandwidth bound (bench/bandwidth.c)\n")
        L.append("Read kernel: one work-item per row, float16 loads, the caller's array wrapped "
                 "per call with CL_MEM_USE_HOST_PTR as the library does (wrap + launch + read "
                 "back + release); bound = fastest of work-group sizes 1, 2 and the runtime's "
                 "choice. `x bound` = method time / bound.\n")
        L.append("| size | MB | read, same field ms | read, fields cycled ms | read, batched "
                 "ms/field | kernel only (event) ms | misaligned +16 B ms | memcpy ms | host sum "
                 "ms | empty launch us | "
                 + " | ".join(f"{m} x bound" for m in SINGLE_PASS) + " |")
        L.append("|" + " --- |" * (10 + len(SINGLE_PASS)))
        by = {sr["size"]: sr for sr in result["sizes"]}
        for b in result["bandwidth"]:
            if "error" in b:
                L.append(f"| {b['size']} | error: {b['error'][:100]} |")
                continue
            s = b["stats"]
            fr = []
            for m in SINGLE_PASS:
                row = find_row(by[b["size"]], m) if b["size"] in by else None
                if row is None:
                    fr.append("-")
                    continue
                txt = f"{row['single']['median_ms'] / b['stream_ms']:.2f}"
                if "single_hot" in row:
                    txt += f" / {row['single_hot']['median_ms'] / b['bound_ms']:.2f}"
                fr.append(txt)
            L.append(f"| {b['size']} | {b['bytes'] / 1e6:.2f} | {b['bound_ms']:.3f} | "
                     f"{b['stream_ms']:.3f} | {b['batch_ms']:.3f} | "
                     f"{s['read_event']['median_ms']:.3f} | {s['read_misalign']['median_ms']:.3f}"
                     f" | {s['memcpy']['median_ms']:.3f} | {s['host_sum']['median_ms']:.3f} | "
                     f"{s['empty_launch']['median_ms'] * 1e3:.1f} | " + " | ".join(fr) + " |")
        L.append("\n`x bound`: single (fields cycled) / read (fields cycled), then same field / "
                 "read same field. Batched read: all fields of the block in one 2-D launch "
                 "(best of work-groups of one item and the runtime's choice). memcpy and host "
                 "sum: one thread, the same field repeated.\n")
    if any(sr.get("components") for sr in result["sizes"]):
        L.append("## Where the time goes\n")
        L.append("Same field repeated. *moments*: `Plan.moments` (the full 41-sum pass of "
                 "bh-rotation / bh-general / the sign of every method); *given-T*: "
                 "`Plan.rotation_given` ([EB] eq. 14 in double, the last pass of every "
                 "subspace method), timed in turn with subspace-biased, whose constraint pass is "
                 "the difference; *C call*: bh-translation through cffi straight to "
                 "`fm_plan_estimate` / `fm_plan_estimate_batch`, without the Python wrapper, timed "
                 "alternately with the Python call (*Python layer*: the median difference; "
                 "batched over the whole block); *read*: the bandwidth bound (same field).\n")
        L.append("| size | moments ms | given-T ms | subspace-biased ms | its constraint pass ms "
                 "| bh-translation Python ms | C call ms | "
                 "Python layer ms | batched Python ms/field | batched C ms/field | Python layer "
                 "ms/field | read ms |")
        L.append("|" + " --- |" * 12)
        bwb = {b["size"]: b for b in result.get("bandwidth", []) if "bound_ms" in b}
        for sr in result["sizes"]:
            c = sr.get("components", {})
            if "error" in c:
                L.append(f"| {sr['size']} | error: {c['error'][:100]} |")
                continue
            rd = f"{bwb[sr['size']]['bound_ms']:.3f}" if sr["size"] in bwb else "-"
            L.append(f"| {sr['size']} | {fmt_ms(c.get('moments_full'))} | "
                     f"{fmt_ms(c.get('given_t'))} | {fmt_ms(c.get('subspace_biased'))} | "
                     f"{fmt_ms(c.get('constraints_by_difference'))} | "
                     f"{fmt_ms(c.get('py_single_bh_translation'))} | "
                     f"{fmt_ms(c.get('c_single_bh_translation'))} | "
                     f"{fmt_ms(c.get('py_overhead_single'))} | "
                     f"{fmt_ms(c.get('py_batch_bh_translation'))} | "
                     f"{fmt_ms(c.get('c_batch_bh_translation'))} | "
                     f"{fmt_ms(c.get('py_overhead_batch'))} | "
                     f"{rd} |")
        for sr in result["sizes"]:
            curve = sr.get("components", {}).get("c_batch_curve")
            if curve and sr["size"] == "320x240":
                L.append(f"\nbh-translation C batch call at {sr['size']}, us per field against "
                         "the number of fields per call: " +
                         ", ".join(f"N = {n}: {t * 1e3:.0f}" for n, t in curve) + ".")
        kt = result.get("kernel_timing", {}).get("calls")
        if kt:
            L.append("\nPoCL's own command timings (a subprocess with POCL_DEBUG=timing, median "
                     "of 3 calls; the end-to-end time includes the timing printout):\n")
            L.append("| call | end to end ms | kernels ms | each kernel ms | read-backs ms |")
            L.append("| --- | --- | --- | --- | --- |")
            for k in kt:
                L.append(f"| {k['call']} | {k['call_ms']:.3f} | {k['kernels_ms']:.3f} | "
                         f"{', '.join(f'{v:.3f}' for v in k['per_kernel_ms'])} | "
                         f"{k['other_commands_ms']:.3f} |")
        L.append("")
    oc = result.get("opencv")
    if oc:
        L.append("## OpenCV findEssentialMat (USAC_MAGSAC) + recoverPose\n")
        if "skipped" in oc:
            L.append(f"Skipped: {oc['skipped']}.\n")
        else:
            L.append(f"OpenCV {oc['version']}, threshold 1 px, prob 0.999, recoverPose "
                     f"distanceThresh 1e6; at {result['args']['opencv_size']}, "
                     f"{result['args']['trials']} noise seeds per scene. *instantaneous*: flow "
                     "from the motion-field model (the library's assumption); *finite*: points "
                     "moved by R = Rodrigues(-Omega), t = -T and reprojected (OpenCV's exact "
                     "two-view problem). Errors: median over seeds of the angle between "
                     "estimated and true T, and of max |Omega - Omega_true|.\n")
            L.append("| scene | estimator | T error deg | Omega error rad/frame | ms |")
            L.append("| --- | --- | --- | --- | --- |")
            groups = {}
            for rec in oc["accuracy"]:
                groups.setdefault((rec["kind"], rec["estimator"]), []).append(rec)
            for (kind, name), recs in groups.items():
                ok = [r for r in recs if "error" not in r]
                if not ok:
                    L.append(f"| {kind} | {name} | error: {recs[0]['error'][:60]} | | |")
                    continue
                L.append(f"| {kind} | {name} | {np.median([r['T_error_deg'] for r in ok]):.4f} | "
                         f"{np.median([r['omega_error'] for r in ok]):.2e} | "
                         f"{np.median([r['ms'] for r in ok]):.1f} |")
            L.append("\n| size | OpenCV 2,000 points ms | OpenCV all points ms |")
            L.append("| --- | --- | --- |")
            for rec in oc["timing"]:
                L.append(f"| {rec['size']} | {fmt_ms(rec['pts2000'])} | "
                         f"{fmt_ms(rec.get('all')) if 'all' in rec else 'not run (too slow)'} |")
            L.append("")
    if result.get("scaling"):
        L.append("## Cost against image size\n")
        L.append("Least squares t = a + b * pixels over the sizes; p: exponent of a log-log fit "
                 "(1 = linear).\n")
        L.append("| method | S | mode | b ns/pixel | a ms | R^2 | p |")
        L.append("| --- | --- | --- | --- | --- | --- | --- |")
        for s in result["scaling"]:
            L.append(f"| {s['method']} | {s['S']} | {s['mode']} | {s['ns_per_pixel']:.3g} | "
                     f"{s['intercept_ms']:.3g} | {s['r2']:.4f} | {s['loglog_exponent']:.2f} |")
        L.append("")
    if result.get("threads"):
        L.append("## PoCL threads\n")
        L.append("Each column a subprocess with POCL_MAX_PTHREAD_COUNT = n (PoCL 3.1; "
                 "POCL_CPU_MAX_CU_COUNT, its PoCL >= 4 name, is set too). More cores: "
                 "`bench/run.py --threads 1,2,4,8` on a bigger machine.\n")
        thr = [t for t in result["threads"] if "rows" in t]
        if thr:
            L.append("| what | " + " | ".join(f"{t['threads']} thread(s) ms" for t in thr)
                     + " | speed-up |")
            L.append("|" + " --- |" * (len(thr) + 2))
            for i, row in enumerate(thr[0]["rows"]):
                vals = [t["rows"][i]["stats"]["median_ms"] if i < len(t["rows"]) else float("nan")
                        for t in thr]
                L.append(f"| {row['what']} | " + " | ".join(f"{v:.3g}" for v in vals)
                         + f" | {vals[0] / vals[-1]:.2f}x |")
        for t in result["threads"]:
            if "error" in t:
                L.append(f"\n{t['threads']} threads: error {t['error'][:200]}")
        L.append("")
    c = result.get("context")
    if c and "warm" in c:
        L.append("## Context creation\n")
        cold = (f"{c['cold_ms']:.0f} ms" if "cold_ms" in c else "not measured (--quick)")
        L.append(f"Fresh process, warm PoCL kernel cache: {fmt_ms(c['warm'])} ms (median of "
                 f"{c['warm']['n']}); `import flowmotion` {fmt_ms(c['import'])} ms; cold cache "
                 f"(empty POCL_CACHE_DIR): {cold}; a second "
                 f"context in a warm process: {c['in_process_ms']:.0f} ms.\n")
    if result.get("goals"):
        L.append("## Goals (issue 6)\n")
        L.append("| goal | target | measured | met | detail |")
        L.append("| --- | --- | --- | --- | --- |")
        for gl in result["goals"]:
            L.append(f"| {gl['goal']} | {gl['target']} | {gl['measured']:.3g} | "
                     f"{'yes' if gl['met'] else 'no'} | {gl['detail']} |")
        L.append("")
    if result.get("goals_issue12"):
        L.append("## Goals (issue 12)\n")
        L.append("Each a ratio of two rows of this run (or a rate); `met` as the issue asks.\n")
        L.append("| goal | target | measured | met | detail |")
        L.append("| --- | --- | --- | --- | --- |")
        for gl in result["goals_issue12"]:
            L.append(f"| {gl['goal']} | {gl['target']} | {gl['measured']:.3g} | "
                     f"{'yes' if gl['met'] else 'no'} | {gl['detail']} |")
        L.append("")
    if result.get("flow_hs"):
        L.extend(flow_hs.markdown(result["flow_hs"]))
        L.append("")
    with atomic_write(path, "w") as fh:
        fh.write("\n".join(L))


def write_plot(result, path, log):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log("plot: matplotlib not installed, bench.png skipped")
        return False
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2))
    for ax in axes:
        ax.set_prop_cycle(color=plt.get_cmap("tab20").colors)
    series = {}
    for sr in result["sizes"]:
        for row in sr["rows"]:
            if "single" in row and "robust" not in row["S"]:  # (robust: 2 sizes only)
                series.setdefault(f"{row['method']} S={row['S']}", []).append(
                    (sr["pixels"] / 1e6, row["single"]["median_ms"],
                     row.get("batched", {}).get("median_ms")))
        for row in sr["numpy"]:
            series.setdefault(f"numpy {row['method']} S={row['S']}", []).append(
                (sr["pixels"] / 1e6, row["time"]["median_ms"], None))
    bw = [(b["pixels"] / 1e6, b["stream_ms"]) for b in result.get("bandwidth", [])
          if "stream_ms" in b]
    for ax, dense in ((axes[0], False), (axes[1], True)):
        for name, pts in sorted(series.items()):
            is_dense = " S=1" in name
            if is_dense != dense:
                continue
            if not dense and name.startswith("bh-translation-"):
                continue
            pts.sort()
            style = "--" if name.startswith("numpy") else "-"
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], style, marker="o", ms=3,
                      label=name)
        if bw and not dense:
            ax.loglog([p[0] for p in bw], [p[1] for p in bw], "k:", lw=2,
                      label="read kernel, fields cycled (bound)")
        ax.set_xlabel("megapixels")
        ax.set_ylabel("ms per field (single call, median)")
        ax.set_title("S = 1 (dense) and numpy" if dense else "S = 8 / one-pass methods")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, ncol=2)
    mi = result["machine"]
    pocl = re.search(r"PoCL [^ ]+", mi["pocl_version"] or "")
    fig.suptitle(f"libflowmotion on {mi['cpu_model']} ({mi['logical_cpus']} CPUs), "
                 f"{pocl.group(0) if pocl else mi['pocl_version']}, {result['date'][:10]}",
                 fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return True


# ------------------------------------------------------------------ main --
def parse_sizes(text):
    out = []
    for part in text.split(","):
        try:
            w, h = (int(v) for v in part.lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"sizes must be like 320x240,640x480; got {part!r}")
        if w < 16 or h < 16:
            raise argparse.ArgumentTypeError(f"size {part} is too small (at least 16x16)")
        out.append((w, h))
    return out


def parse_threads(text):
    try:
        out = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"threads must be like 1,2; got {text!r}")
    if any(n < 1 for n in out):
        raise argparse.ArgumentTypeError("thread counts must be positive")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a ~1 minute subset")
    ap.add_argument("--out", default=None, help="output directory (default bench/results, "
                    "bench/results/quick with --quick)")
    ap.add_argument("--sizes", type=parse_sizes, default=None,
                    help="comma-separated WxH (default 320x240,640x480,1280x720,1920x1080)")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds of repeats per timed cell (default 0.5, quick 0.1)")
    ap.add_argument("--threads", type=parse_threads, default=[1, 2],
                    help="PoCL thread counts to compare (default 1,2)")
    ap.add_argument("--trials", type=int, default=None, help="noise seeds per OpenCV scene")
    ap.add_argument("--no-opencv", action="store_true")
    ap.add_argument("--no-numpy", action="store_true")
    ap.add_argument("--no-flow", action="store_true", help="skip the Horn-Schunck rows")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--bandwidth-bin", default=None, help="a built fm_bandwidth "
                    "(default: compile bench/bandwidth.c with cc, else build/fm_bandwidth)")
    ap.add_argument("--from-json", default=None, metavar="BENCH_JSON",
                    help="only rewrite bench.md and bench.png from a saved bench.json")
    ap.add_argument("--child-threads", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child-kernel-timing", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.budget is not None and not args.budget >= 0:
        ap.error(f"--budget must be a non-negative number of seconds, got {args.budget}")
    if args.trials is not None and args.trials < 1:
        ap.error(f"--trials must be at least 1, got {args.trials}")
    if args.budget is None:
        args.budget = 0.1 if args.quick else 0.5
    if args.child_threads:
        thread_child(args)
        return 0
    if args.child_kernel_timing:
        kernel_timing_child(args)
        return 0
    if args.from_json:
        with open(args.from_json) as fh:
            result = json.load(fh)
        out_dir = args.out or os.path.dirname(os.path.abspath(args.from_json))
        write_markdown(result, os.path.join(out_dir, "bench.md"))
        if not args.no_plot:
            write_plot(result, os.path.join(out_dir, "bench.png"), print)
        print(f"rewrote {out_dir}/bench.md{'' if args.no_plot else ', bench.png'}")
        return 0
    t_start = time.perf_counter()
    if args.sizes is None:
        args.sizes = SIZES
    if args.trials is None:
        args.trials = 2 if args.quick else 3
    args.opencv_size = (640, 480) if not args.quick else (320, 240)
    args.opencv_all_max = 640 * 480 if not args.quick else 320 * 240
    args.ctx_repeats = 3 if args.quick else 5
    out_dir = args.out or (os.path.join(HERE, "results", "quick") if args.quick else
                            os.path.join(HERE, "results"))
    os.makedirs(out_dir, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    load_before = loadavg()
    ctx = flowmotion.Context()
    bw_exe, bw_tmp = bandwidth_binary(args.bandwidth_bin, log)
    pocl_version = "unknown"
    result = {"command": " ".join(["bench/run.py"] + (argv if argv is not None else sys.argv[1:])),
              "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
              "load_before": load_before, "sizes": [], "bandwidth": []}
    try:
        # bandwidth first: it also says which PoCL this is
        if bw_exe:
            for (w, h) in args.sizes:
                try:
                    b = run_bandwidth(bw_exe, w, h, 10 if args.quick else 30,
                                      batch_cap(w * h * 8))
                    b["size"], b["pixels"] = f"{w}x{h}", w * h
                    pocl_version = b["platform_version"]
                    log(f"bandwidth {w}x{h}: read {b['bound_ms']:.3f} ms, memcpy "
                        f"{b['stats']['memcpy']['median_ms']:.3f} ms")
                except Exception as exc:
                    b = {"size": f"{w}x{h}", "pixels": w * h, "error": str(exc)}
                    log(f"bandwidth {w}x{h}: {exc}")
                result["bandwidth"].append(b)
        else:
            log("bandwidth: no fm_bandwidth and no C compiler; bound not measured")
        result["machine"] = machine_info(ctx.device_name, pocl_version)
        log(f"machine: {result['machine']['cpu_model']}, {result['machine']['logical_cpus']} "
            f"CPUs, {pocl_version}")

        quick_methods = ["bh-translation", "bh-rotation", "bh-general", "subspace-biased",
                         "subspace-whitened", "subspace-optimized"]
        for (w, h) in args.sizes:
            m8 = quick_methods if args.quick else list(flowmotion.METHODS)
            if args.quick:
                m1 = ["subspace-biased"] if w * h <= 640 * 480 else []
            else:
                m1 = SUBSPACE
            result["sizes"].append(bench_size(ctx, w, h, args, m8, m1, log))

        if not args.no_opencv:
            result["opencv"] = bench_opencv(ctx, args, log)
        result["threads"] = bench_threads(args, bw_exe, log)
        result["kernel_timing"] = bench_kernel_timing(log)
        result["context"] = bench_context(args, log)
        if not args.no_flow:
            result["flow_hs"] = flow_hs.bench_flow(ctx, args, log)
    finally:
        if bw_tmp:
            shutil.rmtree(bw_tmp, ignore_errors=True)
        ctx.close()
    result["scaling"] = fit_scaling(result["sizes"])
    result["goals"] = goals(result)
    result["goals_issue12"] = goals_issue12(result)
    result["load_after"] = loadavg()
    result["runtime_s"] = time.perf_counter() - t_start
    result["args"] = {"quick": args.quick, "budget_s": args.budget, "threads": args.threads,
                      "trials": args.trials, "opencv_size": "%dx%d" % args.opencv_size,
                      "sizes": ["%dx%d" % s for s in args.sizes]}
    with atomic_write(os.path.join(out_dir, "bench.json"), "w") as fh:
        json.dump(result, fh, indent=1)
    write_markdown(result, os.path.join(out_dir, "bench.md"))
    if not args.no_plot:
        write_plot(result, os.path.join(out_dir, "bench.png"), log)
    log(f"wrote {out_dir}/bench.json, bench.md{'' if args.no_plot else ', bench.png'} in "
        f"{result['runtime_s']:.0f} s")
    for gl in result["goals"] + result["goals_issue12"]:
        log(f"  goal {gl['goal']}: {gl['measured']:.3g} (target {gl['target']}) "
            f"{'met' if gl['met'] else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
