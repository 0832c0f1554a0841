#!/usr/bin/env python3
"""Scaling of flowmotion.distributed with the number of Dask workers (not named
distributed.py: that would shadow the distributed package).

    .venv/bin/python bench/dask_scaling.py              # 400 fields of 320 x 240, 3 runs
    .venv/bin/python bench/dask_scaling.py --n 100 --runs 1 --out /tmp/d   # a quick look

N flow fields (general motion, random depth, 0.1 px noise) are written as
Middlebury .flo files to a temporary folder (or --data DIR, kept), then
estimated (bh-translation unless --method) five ways, each timed as the
median of --runs runs after one warm-up run:

* ``inproc_files``: one process reads the files (flowmotion.io.read_flow)
  and estimates them with Plan.estimate_many, chunk 64;
* ``inproc_memory``: the same fields already in memory, one
  Plan.estimate_many call;
* ``paths_k``: flowmotion.distributed.estimate(paths) on a LocalCluster of k
  worker processes (threads_per_worker=1): the client sends file names, each
  worker reads its own files;
* ``arrays_k``: the client reads the files and calls
  flowmotion.distributed.estimate(array), which ships every field to the
  workers (the only way before issue 13).

Cluster start-up is not timed; the warm-up run has created every worker's
Context and Plan, and the files are in the page cache. Writes
distributed.json and distributed.md to --out (bench/results) through
flowmotion.io.atomic_write.

Caveat: on a machine with few cores the workers share them with each other,
with PoCL's own threads (each worker's OpenCL device uses every core) and
with whatever else runs; k workers can then only spread the Python-side
work (file reading, task overhead) over the cores, and the scaling says
little about k separate machines.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import tempfile
import time

import numpy as np

import flowmotion
import flowmotion.distributed as fmd
from flowmotion import io as fio

HERE = pathlib.Path(__file__).resolve().parent


def make_fields(folder, n, width, height, seed=13):
    """Write n .flo files of general motion; returns (paths, camera)."""
    cam = flowmotion.Camera.from_fov(width, height, 60.0)
    rng = np.random.default_rng(seed)
    cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                             np.arange(height, dtype=np.float64))
    x, y = (cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy
    paths = []
    for i in range(n):
        name = folder / f"flow_{i:05d}.flo"
        paths.append(str(name))
        if name.exists():
            continue
        T = np.array([0.3 * np.sin(i / 7), 0.2 * np.cos(i / 11), 1.0])
        T /= np.linalg.norm(T)
        A, B, C = 0.002, -0.001, 0.003 * np.cos(i / 5)
        Z = rng.uniform(2, 10, (height, width))
        u = (-T[0] + x * T[2]) / Z + A * x * y - B * (1 + x * x) + C * y
        v = (-T[1] + y * T[2]) / Z + A * (1 + y * y) - B * x * y - C * x
        flow = np.stack([u * cam.fx, v * cam.fy], axis=-1)
        flow += rng.normal(0, 0.1, flow.shape)
        fio.write_flo(name, flow.astype(np.float32))
    return paths, cam


def timed(fn, runs):
    """fn() once to warm up, then `runs` timed calls: (median s, all s, last result)."""
    out = fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=400, help="number of fields (400)")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--runs", type=int, default=3, help="timed runs per case (median)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--chunk", type=int, default=50, help="fields per Dask task (50)")
    ap.add_argument("--method", default="bh-translation")
    ap.add_argument("--data", type=pathlib.Path, help="folder for the .flo files (kept)")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "results")
    args = ap.parse_args(argv)

    import distributed

    tmp = None
    if args.data is None:
        tmp = tempfile.TemporaryDirectory(prefix="fm-bench-dist-")
        folder = pathlib.Path(tmp.name)
    else:
        folder = args.data
        folder.mkdir(parents=True, exist_ok=True)
    try:
        paths, cam = make_fields(folder, args.n, args.width, args.height)
        size_mb = sum(os.path.getsize(p) for p in paths) / 1e6
        print(f"{args.n} fields of {args.width} x {args.height} in {folder} ({size_mb:.0f} MB)",
              flush=True)
        cases = {}

        with flowmotion.Context() as ctx, ctx.plan(args.width, args.height, cam) as plan:
            def inproc_files():
                return plan.estimate_many((fio.read_flow(p) for p in paths),
                                          method=args.method, chunk=64)

            med, times, ref = timed(inproc_files, args.runs)
            cases["inproc_files"] = {"median_s": med, "runs_s": times}
            print(f"inproc_files   {med:7.3f} s", flush=True)
            block = np.stack([fio.read_flow(p) for p in paths])

            def inproc_memory():
                return plan.estimate_many(block, method=args.method)

            med, times, _ = timed(inproc_memory, args.runs)
            cases["inproc_memory"] = {"median_s": med, "runs_s": times}
            print(f"inproc_memory  {med:7.3f} s", flush=True)
        want = np.array([m.T for m in ref])

        for k in args.workers:
            t0 = time.perf_counter()
            cluster = distributed.LocalCluster(n_workers=k, threads_per_worker=1,
                                               processes=True, dashboard_address=None,
                                               silence_logs=40)
            client = distributed.Client(cluster)
            start_s = time.perf_counter() - t0
            try:
                for mode in ("paths", "arrays"):
                    def run():
                        data = paths if mode == "paths" else \
                            np.stack([fio.read_flow(p) for p in paths])
                        return fmd.estimate(data, cam, method=args.method, chunk=args.chunk,
                                            client=client)

                    med, times, df = timed(run, args.runs)
                    got = df[["T_x", "T_y", "T_z"]].to_numpy()
                    same = bool(np.array_equal(got, want))
                    cases[f"{mode}_{k}"] = {"median_s": med, "runs_s": times, "workers": k,
                                            "same_as_inproc": same,
                                            "cluster_start_s": start_s}
                    print(f"{mode}_{k:<8} {med:7.3f} s  (same T as in-process: {same})",
                          flush=True)
            finally:
                client.close()
                cluster.close()
    finally:
        if tmp is not None:
            tmp.cleanup()

    base = cases["inproc_files"]["median_s"]
    for c in cases.values():
        c["vs_inproc_files"] = c["median_s"] / base
        c["fields_per_s"] = args.n / c["median_s"]
    result = {
        "what": "flowmotion.distributed scaling: file paths read on the workers vs arrays "
                "shipped by the client vs one process",
        "n": args.n, "width": args.width, "height": args.height, "method": args.method,
        "chunk": args.chunk, "runs": args.runs, "data_mb": round(size_mb, 1),
        "cpu_count": os.cpu_count(), "load_average": os.getloadavg(),
        "python": sys.version.split()[0], "machine": platform.platform(),
        "flowmotion": flowmotion.__version__, "cases": cases,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    with fio.atomic_write(args.out / "distributed.json", "w") as f:
        json.dump(result, f, indent=2)
    lines = [
        "# flowmotion.distributed: scaling with the number of workers",
        "",
        f"{args.n} fields of {args.width} x {args.height} ({size_mb:.0f} MB of .flo files), "
        f"{args.method}, {args.chunk} fields per task, median of {args.runs} runs after a "
        f"warm-up; LocalCluster(n_workers=k, threads_per_worker=1). "
        f"{os.cpu_count()} cores, load average at the end "
        f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}.",
        "",
        "| case | workers | time (s) | fields/s | vs one process reading the files |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, c in cases.items():
        lines.append(f"| {name} | {c.get('workers', '-')} | {c['median_s']:.3f} | "
                     f"{c['fields_per_s']:.0f} | {c['vs_inproc_files']:.2f}x |")
    lines += [
        "",
        "paths: the client sends file names and each worker reads its own files; arrays: the "
        "client reads the files and ships the fields to the workers; inproc_memory: the fields "
        "already in memory, one estimate_many call. Caveat: the workers share "
        "the machine's cores with each other, with PoCL's threads and with other work, so "
        "this measures overheads more than what k machines would give.",
        "",
    ]
    with fio.atomic_write(args.out / "distributed.md", "w") as f:
        f.write("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
