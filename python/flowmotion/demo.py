"""The built-in default job: synthetic scenes of known motion, every method
run on them, its estimate printed beside the truth with the error.

    python -m flowmotion.demo [--width W] [--height H] [--fov DEG] [--noise RHO] [--seed N]
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

import flowmotion


def motion_field(width, height, cam, T, omega, depth):
    """u = (1/Z) A T + B Omega ([BH] eq. 8), in pixels per frame."""
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x, y = (cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy
    A, B, C = omega
    u = (-T[0] + x * T[2]) / depth + A * x * y - B * (1 + x * x) + C * y
    v = (-T[1] + y * T[2]) / depth + A * (1 + y * y) - B * x * y - C * x
    return np.stack([u * cam.fx, v * cam.fy], axis=-1)


def angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def fmt(v, spec):
    return "(" + ", ".join(format(float(x), spec) for x in v) + ")"


# scene name -> (methods to run, T, omega); T is normalised below
SCENES = {
    "pure translation": (("bh-translation", "bh-lagrange", "bh-translation-wz",
                          "bh-translation-uv"), (0.3, -0.1, 1.0), (0.0, 0.0, 0.0)),
    "pure rotation": (("bh-rotation",), (0.0, 0.0, 0.0), (0.002, -0.001, 0.003)),
    "general motion (T 30 deg off-axis)": (
        ("bh-general", "bh-ml2", "subspace-biased", "subspace-dithered", "subspace-unbiased",
         "subspace-whitened", "subspace-optimized"),
        (0.45, -0.25, 0.86), (0.002, -0.001, 0.003)),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fov", type=float, default=60.0, help="horizontal field of view, degrees")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="Gaussian flow noise, fraction of the mean flow length ([EB] 2.1)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    cam = flowmotion.Camera.from_fov(args.width, args.height, args.fov)
    t0 = time.perf_counter()
    ctx = flowmotion.Context()
    t_ctx = time.perf_counter() - t0
    plan = ctx.plan(args.width, args.height, cam)
    print(f"libflowmotion {flowmotion.__version__} on {ctx.device_name} "
          f"(context {1e3 * t_ctx:.0f} ms)")
    print(f"scene: {args.width}x{args.height}, fx = fy = {cam.fx:.1f} px ({args.fov:g} deg), "
          f"depth uniform in [2, 10], noise {100 * args.noise:g}% of the mean flow, seed {args.seed}")
    depth = rng.uniform(2.0, 10.0, size=(args.height, args.width))
    for scene, (methods, T, omega) in SCENES.items():
        T = np.asarray(T, float)
        if np.any(T):
            T = T / np.linalg.norm(T)
        flow = motion_field(args.width, args.height, cam, T, omega, depth)
        if args.noise > 0:
            sigma = args.noise * np.mean(np.hypot(flow[..., 0], flow[..., 1]))
            flow = flow + rng.normal(0.0, sigma, flow.shape)
        flow = flow.astype(np.float32)
        print(f"\n{scene}: true T = {fmt(T, '.5f')}, true omega = {fmt(omega, '.6f')} rad/frame")
        for method in (*methods, "auto"):  # auto: the default, which chooses the model
            try:
                plan.estimate(flow, method=method)  # first call: PoCL compiles the kernels
                t0 = time.perf_counter()
                m = plan.estimate(flow, method=method)
            except flowmotion.FlowmotionError as exc:
                print(f"  {method:18s} failed: {exc}")
                continue
            ms = 1e3 * (time.perf_counter() - t0)
            parts = []
            if m.has_translation:
                parts.append(f"T = {fmt(m.T, '.5f')}  error {angle_deg(m.T, T):.2e} deg")
            if m.has_rotation:
                err = np.max(np.abs(m.omega - np.asarray(omega)))
                parts.append(f"omega = {fmt(m.omega, '.6f')}  max error {err:.1e} rad/frame")
            if method == "auto":
                told = f"model {m.model}"
                if m.has_translation:
                    told += f", T_sigma {m.T_sigma_deg:.1e} deg"
                parts.insert(0, told)
            print(f"  {method:18s} " + "; ".join(parts) +
                  f"  (condition {m.condition:.3g}, {m.n_valid} px, {ms:.1f} ms)")
    plan.close()
    ctx.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
