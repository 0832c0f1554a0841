"""Cost of the lens-distortion resampling (flowmotion.distortion) at
640 x 480: building the map once per (camera, size), and per field the
pinhole flow (bilinear gather + inversion), next to the estimate itself.

    .venv/bin/python bench/distortion.py [--repeat N]

Prints the median of N runs in ms (a machine shared with other jobs gives
noisy numbers: take the median of a quiet run)."""
import argparse
import statistics
import time

import numpy as np

import flowmotion
from flowmotion import distortion as fd
from flowmotion import synth


def median_ms(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeat", type=int, default=7)
    a = p.parse_args()
    W, H = 640, 480
    # the OpenCV sample calibration of tests/python/data/calib/opencv.yaml
    cam = flowmotion.Camera.from_K([[523.16, 0, 318.76], [0, 524.90, 242.11], [0, 0, 1]],
                                   (-0.2846, 0.1037, 0.0012, -0.0004, -0.0168))
    T = np.array([0.05, -0.03, 0.1])
    flow = synth.motion_field(cam.pinhole, W, H, T, (0.003, -0.002, 0.004),
                                         3.0).astype(np.float32)
    build = median_ms(lambda: fd.Undistortion(cam, W, H), a.repeat)
    und = fd.Undistortion(cam, W, H)
    per_field = median_ms(lambda: und.flow(flow), a.repeat)
    plan = flowmotion.default_context().plan(W, H, cam)
    pin = flowmotion.default_context().plan(W, H, cam.pinhole)
    plan.estimate(flow, "bh-general")
    with_d = median_ms(lambda: plan.estimate(flow, "bh-general"), a.repeat)
    without = median_ms(lambda: pin.estimate(flow, "bh-general"), a.repeat)
    print(f"{W}x{H}, 5 coefficients: map {build:.1f} ms once; resampling {per_field:.1f} ms "
          f"per field; bh-general {without:.1f} ms pinhole, {with_d:.1f} ms with distortion "
          f"({und.n_valid} of {W * H} pinhole pixels valid)")


if __name__ == "__main__":
    main()
