"""The Horn-Schunck rows of the benchmark (bench/run.py): accuracy and time
per pair of flowmotion.flow.horn_schunck beside OpenCV's DIS (medium preset)
and Farneback on the same pairs (issue 11, item 5).

Pairs:
* Yosemite yos09 -> yos10 (316 x 252, ../shared/data/yosemite): Barron's
  average angular error on the ground pixels against the ground truth;
* scikit-image's stereo_motorcycle (741 x 500, Middlebury 2014, disparities
  7-60 px): mean end-point error over the pixels with a known disparity whose
  match lies inside the right image (flow = (-disparity, 0));
* natural-looking random textures (plane waves, 1/f amplitudes) moved by a
  40-60 px translation and by a zoom / rotation reaching 40-60 px at the
  corners, rendered exactly, at 320 x 240 and 640 x 480: mean end-point
  error over the pixels whose match lies inside the frame.
Also, on the 14 consecutive Yosemite pairs (yos02 -> yos16), the error of
the camera translation from each flow (flowmotion.estimate(flow, camera,
"bh-ml2", robust="tukey") against the README's T).

Run alone with ``.venv/bin/python bench/flow_hs.py [--quick]`` (prints the
markdown), or as part of bench/run.py. OpenCV (opencv-python-headless) and
scikit-image are optional; their rows are skipped without them.
"""
from __future__ import annotations

import time
import warnings

import numpy as np

import flowmotion
from flowmotion import flow as fmflow
from flowmotion.synth import moved_texture_pair

CAMERA = flowmotion.Camera(324.2, 324.2, 157.5, 125.5)
T_YOSEMITE = np.array([-0.0046, -0.1721, 0.9851]) / np.linalg.norm([-0.0046, -0.1721, 0.9851])
BEFORE = {"smooth_eps": 0, "data_eps": 0, "alpha": 0.15, "alpha_level_factor": 1.0,
          "levels": 4, "warps": 3, "symmetric": False}


def epe(flow, truth, mask):
    return float(np.hypot(flow[..., 0] - truth[..., 0], flow[..., 1] - truth[..., 1])[mask].mean())


def aae(flow, truth, mask):
    """Barron, Fleet & Beauchemin's average angular error, degrees."""
    u, v = flow[..., 0][mask].astype(np.float64), flow[..., 1][mask].astype(np.float64)
    a, b = truth[..., 0][mask].astype(np.float64), truth[..., 1][mask].astype(np.float64)
    cos = (u * a + v * b + 1) / np.sqrt((u * u + v * v + 1) * (a * a + b * b + 1))
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def scenes(quick):
    """name -> (frame0, frame1, truth, mask, metric)."""
    out = {}
    try:
        from flowmotion import io, yosemite
        data = yosemite.find_data(None)
        gt, mask, f0, f1 = yosemite.load(data)
        out["Yosemite 09->10"] = (f0, f1, gt, mask & np.isfinite(gt).all(-1), "AAE deg")
    except (FileNotFoundError, OSError):
        pass
    try:
        from skimage import data as skdata
        left, right, disp = skdata.stereo_motorcycle()
        grey = np.array([0.299, 0.587, 0.114])
        known = np.isfinite(disp)
        d = np.where(known, disp, 0.0)
        known &= np.arange(disp.shape[1])[None, :] - d >= 0
        out["stereo_motorcycle"] = (left.astype(np.float64) @ grey,
                                    right.astype(np.float64) @ grey,
                                    np.stack([-d, np.zeros_like(d)], -1), known, "EPE px")
    except Exception:  # scikit-image absent, or without its bundled files
        pass
    shapes = [(240, 320)] if quick else [(240, 320), (480, 640)]
    for shape in shapes:
        hd = 0.5 * np.hypot(*shape)
        tag = f"{shape[1]}x{shape[0]}"
        out[f"translation 52 px {tag}"] = moved_texture_pair(shape, 3, shift=(-44.0, 27.0)) + ("EPE px",)
        out[f"zoom 1+55/r {tag}"] = moved_texture_pair(shape, 4, zoom=1 + 55 / hd) + ("EPE px",)
        out[f"rotation 55 px {tag}"] = moved_texture_pair(shape, 5, rot_deg=np.degrees(55 / hd)) + (
            "EPE px",)
    return out


def methods(ctx):
    """name -> fn(frame0, frame1) -> flow."""
    def hs(**kw):
        def run(a, b):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", fmflow.FlowWarning)
                return fmflow.horn_schunck(a, b, context=ctx, **kw)
        return run
    out = {"horn_schunck defaults": hs(),
           "horn_schunck one way (symmetric=False)": hs(symmetric=False),
           "horn_schunck squares, 4 levels (before issue 11)": hs(**BEFORE)}
    try:
        import cv2
    except ImportError:
        return out

    def u8(a, b):
        lo, hi = min(a.min(), b.min()), max(a.max(), b.max())
        s = 255.0 / (hi - lo) if hi > lo else 1.0
        return (np.round((a - lo) * s).astype(np.uint8), np.round((b - lo) * s).astype(np.uint8))

    def dis(a, b):
        a, b = u8(a, b)
        return cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(a, b, None)

    def farneback(a, b):
        a, b = u8(a, b)
        return cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)

    out["OpenCV DIS medium"] = dis
    out["OpenCV Farneback (0.5, 3, 15, 3, 5, 1.2)"] = farneback
    return out


def _time(fn, a, b, budget):
    fn(a, b)  # warm-up (plan creation, kernel compilation)
    ts, t_end = [], time.perf_counter() + budget
    while len(ts) < 3 or (time.perf_counter() < t_end and len(ts) < 50):
        t0 = time.perf_counter()
        fn(a, b)
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def yosemite_motion(fns, log):
    """T error (deg) of bh-ml2 + Tukey on each flow over yos02 -> yos16."""
    try:
        from flowmotion import io, yosemite
        data = yosemite.find_data(None)
        frames = [io.read_gray(data / "frames" / f"yos{i:02d}.pgm") for i in range(2, 17)]
    except (FileNotFoundError, OSError):
        return {}
    out = {}
    for name, fn in fns.items():
        errs = []
        for a, b in zip(frames, frames[1:]):
            m = flowmotion.estimate(np.ascontiguousarray(fn(a, b), np.float32), CAMERA,
                                    "bh-ml2", robust="tukey")
            T = np.asarray(m.T, np.float64)
            errs.append(float(np.degrees(np.arccos(min(1.0, abs(T @ T_YOSEMITE) /
                                                       np.linalg.norm(T))))))
        out[name] = {"median_deg": float(np.median(errs)), "max_deg": float(np.max(errs)),
                     "errors_deg": errs}
        log(f"yosemite motion, {name}: median {out[name]['median_deg']:.2f} deg, "
            f"max {out[name]['max_deg']:.2f} deg")
    return out


def bench_flow(ctx, args, log):
    quick = getattr(args, "quick", False)
    budget = getattr(args, "budget", 0.5)
    sc = scenes(quick)
    fns = methods(ctx)
    rows = []
    for sname, (a, b, truth, mask, metric) in sc.items():
        for mname, fn in fns.items():
            flow = fn(a, b)
            err = aae(flow, truth, mask) if metric.startswith("AAE") else epe(flow, truth, mask)
            ms = _time(fn, a, b, budget)
            rows.append({"scene": sname, "size": f"{a.shape[1]}x{a.shape[0]}",
                         "method": mname, "metric": metric, "error": err, "ms": ms})
            log(f"flow {sname}, {mname}: {metric} {err:.2f}, {ms:.0f} ms")
    result = {"rows": rows}
    if not quick:
        result["yosemite_motion"] = yosemite_motion(fns, log)
    return result


def markdown(result):
    L = ["## Optical flow: Horn-Schunck beside OpenCV\n",
         "Time per pair: median of repeats after a warm-up call (flowmotion includes the upload, "
         "the pyramid and the download). Errors: Yosemite, Barron's average angular error on "
         "the ground pixels; the others, mean end-point error over the pixels whose match lies "
         "inside the second frame (bench/flow_hs.py).\n",
         "| pair | size | method | error | ms per pair |", "| --- | --- | --- | --- | --- |"]
    for r in result.get("rows", []):
        L.append(f"| {r['scene']} | {r['size']} | {r['method']} | {r['error']:.2f} "
                 f"{r['metric'].split()[1]} | {r['ms']:.0f} |")
    ym = result.get("yosemite_motion")
    if ym:
        L.append("\nCamera translation from each flow on the 14 consecutive Yosemite pairs "
                 "(`estimate(flow, Camera(324.2, 324.2, 157.5, 125.5), \"bh-ml2\", "
                 "robust=\"tukey\")` against T = (-0.0046, -0.1721, 0.9851)):\n")
        L.append("| flow | median error | largest error |")
        L.append("| --- | --- | --- |")
        for name, r in ym.items():
            L.append(f"| {name} | {r['median_deg']:.2f} deg | {r['max_deg']:.2f} deg |")
    return L


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--budget", type=float, default=0.5)
    args = ap.parse_args()
    with flowmotion.Context() as c:
        res = bench_flow(c, args, print)
    print("\n".join(markdown(res)))
