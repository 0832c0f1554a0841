"""Monte Carlo experiments on the estimators: Earnshaw & Blostein's [EB]
Tables 1-3 beside ours, and a noise sweep.

    python -m flowmotion.experiments earnshaw-table1   [--trials 1000] [--depth uniform:2:4] ...
    python -m flowmotion.experiments earnshaw-table2-3 [--trials 1000] ...
    python -m flowmotion.experiments noise-sweep       [--trials 200] [--fov 30,60] ...
    python -m flowmotion.experiments calibration       [--trials 500] [--scenes 8] [--size 64]

Every experiment prints a table; --csv F and --json F write the numbers,
--plot F.png a figure (needs matplotlib; skipped with a message if absent).
The scene of a configuration (its depth map) is drawn once from --seed and
only the flow noise is redrawn per trial, as in [EB] 4.1 ("the optical flow
noise was randomly generated for each trial"), which is also what the
predictions of section 3 describe. Each configuration runs all its trials
through one plan, the noisy fields drawn and estimated in batches.

The paper does not state its depth distribution. The default is independent
per-pixel depth uniform in [2, 4] (units of |T|, as in the tests); --depth
changes it (uniform:A:B, loguniform:A:B, plane:NX:NY:NZ:D, terrain[:ALT[:PITCH]]).
Sigma is known to the unbiased and dithered methods (option sigma_n), as the
paper assumes; --sigma estimated lets the library estimate it.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time

import numpy as np

import flowmotion
from . import analysis, synth
from .io import atomic_write
from .viz import save_figure

NOSWAP = "optimized-noswap"

# ---------------------------------------------------------------------------
# [EB] Tables 1-3, copied from the paper (Earnshaw & Blostein 1996).
# Table 1: 7 x 7 mask, S = 8: method -> noise -> (mean T, Error, swaps)
PAPER_TABLE1 = {
    "subspace-biased": {0.05: ((-.2963, .0045, .9551), .1627, None),
                        0.10: ((-.1371, .0201, .9904), .3253, None)},
    "subspace-dithered": {0.05: ((-.4270, -.0010, .9042), .0224, None),
                          0.10: ((-.2829, .0145, .9590), .1771, None)},
    "subspace-unbiased": {0.05: ((-.5074, -.0018, .8617), .0685, None),
                          0.10: ((-.1401, .0139, .9900), .3220, None)},
    "subspace-whitened": {0.05: ((-.4632, -.0005, .8863), .0180, None),
                          0.10: ((-.3665, -.0030, .9304), .0884, None)},
    NOSWAP: {0.05: ((-.4447, -.0001, .8957), .0028, None),
             0.10: ((-.3073, .0102, .9516), .1515, None)},
    "subspace-optimized": {0.05: ((-.4478, -.0004, .8941), .0008, 2),
                           0.10: ((-.4420, -.0043, .8970), .0072, 313)},
}
PAPER_NAMES = {"subspace-biased": "Biased", "subspace-dithered": "Dithered",
               "subspace-unbiased": "Unbiased", "subspace-whitened": "Whitened",
               NOSWAP: "Optimized", "subspace-optimized": "Optimized (Swapping)"}
# Table 2: 5% noise, S = 4: method -> (predicted mean, simulated mean)
PAPER_TABLE2 = {
    "ideal": ((-0.4472, 0.0000, 0.8944), None),
    "subspace-biased": ((-0.2739, 0.0046, 0.9617), (-0.2740, 0.0045, 0.9617)),
    "subspace-dithered": ((-0.4431, -0.0000, 0.8965), (-0.4491, -0.0013, 0.8935)),
    "subspace-unbiased": ((-0.4841, -0.0012, 0.8750), (-0.4865, -0.0013, 0.8737)),
    "subspace-whitened": ((-0.4570, -0.0010, 0.8895), (-0.4582, -0.0007, 0.8889)),
    "subspace-optimized": (None, (-0.4469, -0.0002, 0.8946)),
}


def _sym(a, b, c, d, e, f):
    """Symmetric 3 x 3 from its upper triangle (11 12 13 22 23 33)."""
    return ((a, b, c), (b, d, e), (c, e, f))


# Table 3 (x 1e-2): method -> (predicted, simulated). The paper prints two
# evident misprints in symmetric matrices, corrected here from the mirrored
# entry: unbiased simulated (1, 2) is printed 1.0648 beside (2, 1) = 0.0648,
# whitened simulated (2, 1) is printed 0.588 beside (1, 2) = 0.0588.
PAPER_TABLE3 = {
    "subspace-biased": (_sym(0.1470, 0.0125, 0.0404, 0.0169, 0.0034, 0.0111),
                        _sym(0.1666, 0.0120, 0.0484, 0.0180, 0.0035, 0.0143)),
    "subspace-dithered": (_sym(4.0900, 0.0951, 2.0291, 0.1604, 0.0472, 1.0067),
                          _sym(4.8203, 0.0836, 1.8541, 0.1546, 0.0543, 1.3659)),
    "subspace-unbiased": (_sym(1.0290, 0.0624, 0.5145, 0.0390, 0.0312, 0.2573),
                          _sym(1.2491, 0.0648, 0.8102, 0.0480, 0.0427, 0.5600)),
    "subspace-whitened": (None, _sym(0.5584, 0.0588, 0.3157, 0.0425, 0.0326, 0.1835)),
    "subspace-optimized": (None, _sym(0.0044, 0.0032, 0.0022, 0.0373, 0.0016, 0.0011)),
}
PAPER_CRLB = _sym(0.0290, 0.0016, 0.0161, 0.0243, 0.0009, 0.0089)  # x 1e-2

SUBSPACE5 = ["subspace-biased", "subspace-dithered", "subspace-unbiased", "subspace-whitened"]


# ---------------------------------------------------------------------------
# [EB] 2.7 without eigenvector swapping, on the public API
def _brent(f, a, b, x, fx, tol=1e-9, maxit=100):
    """Brent's minimiser on [a, b] from x (f(x) = fx): golden sections with
    parabolic steps (the same rule as the library's optimised search)."""
    cg = 0.3819660112501051
    w = v = x
    fw = fv = fx
    d = e = 0.0
    evals = 0
    for _ in range(maxit):
        xm = 0.5 * (a + b)
        tol1 = tol + 1e-10 * abs(x)
        tol2 = 2 * tol1
        if abs(x - xm) <= tol2 - 0.5 * (b - a):
            break
        if abs(e) > tol1:
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2 * (q - r)
            if q > 0:
                p = -p
            q = abs(q)
            etemp, e = e, d
            if abs(p) >= abs(0.5 * q * etemp) or p <= q * (a - x) or p >= q * (b - x):
                e = (a - x) if x >= xm else (b - x)
                d = cg * e
            else:
                d = p / q
                if (x + d) - a < tol2 or b - (x + d) < tol2:
                    d = tol1 if xm - x >= 0 else -tol1
        else:
            e = (a - x) if x >= xm else (b - x)
            d = cg * e
        u = x + d if abs(d) >= tol1 else x + (tol1 if d >= 0 else -tol1)
        fu = f(u)
        evals += 1
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx, evals


class _Grid:
    def __init__(self, camera, width, height):
        cols, rows = np.meshgrid(np.arange(width, dtype=np.float64),
                                 np.arange(height, dtype=np.float64))
        self.x = (cols - camera.cx) / camera.fx
        self.y = (rows - camera.cy) / camera.fy
        self.camera = camera

    def depth_sign(self, flow, T, omega):
        """sign of sum_i (A_i T) . (u_i - B_i Omega), the library's
        positive-depth rule, over the valid pixels."""
        x, y, cam = self.x, self.y, self.camera
        u = flow[..., 0] / cam.fx
        v = flow[..., 1] / cam.fy
        a, b, c = omega
        ru = u - (a * x * y - b * (1 + x * x) + c * y)
        rv = v - (a * (1 + y * y) - b * x * y - c * x)
        s = (-T[0] + x * T[2]) * ru + (-T[1] + y * T[2]) * rv
        return 1.0 if np.nansum(s) >= 0 else -1.0


def optimize_no_swap(plan, flow, grid: _Grid):
    """[EB] 2.7 as first published: T = cos(phi) v1 + sin(phi) v2 (eq. 16)
    with phi searched by Brent on [-pi/4, pi/4] around v1 (no eigenvector
    swapping); v1, v2 from subspace-biased (the eigenvectors of D), the
    objective the flow residual of Plan.rotation_given (eq. 14-15)."""
    m = plan.estimate(flow, method="subspace-biased")
    v1, v2 = m.eigenvectors[:, 0], m.eigenvectors[:, 1]

    def f(phi):
        return plan.rotation_given(flow, math.cos(phi) * v1 + math.sin(phi) * v2).residual

    phi, _, _ = _brent(f, -math.pi / 4, math.pi / 4, 0.0, f(0.0))
    r = plan.rotation_given(flow, math.cos(phi) * v1 + math.sin(phi) * v2)
    T = r.T * grid.depth_sign(flow, r.T, r.omega)
    return T, r.omega, False


def _batch(plan, fields, method):
    """Plan.estimate_many over the (n, H, W, 2) fields; a field that fails
    gives None and the batch resumes after it."""
    out = [None] * len(fields)
    pos = 0
    while pos < len(fields):
        try:
            out[pos:] = plan.estimate_many(fields[pos:], method=method)
            break
        except flowmotion.FlowmotionError as exc:
            bad = pos + int(exc.index)
            out[pos:bad] = exc.completed
            pos = bad + 1
    return out


def run_trials(plan, fields, methods, grid: _Grid):
    """Every method on every field of the (n, H, W, 2) batch through one plan
    (the library's methods in batched calls, Plan.estimate_many). Returns
    method -> dict(T (n, 3), omega (n, 3), swapped (n,), failed (n,), seconds)."""
    n = len(fields)
    out = {}
    for m in methods:
        r = out[m] = {"T": np.full((n, 3), np.nan), "omega": np.full((n, 3), np.nan),
                      "swapped": np.zeros(n, bool), "failed": np.zeros(n, bool),
                      "seconds": 0.0}
        t0 = time.perf_counter()
        if m == NOSWAP:
            results = []
            for f in fields:
                try:
                    results.append(optimize_no_swap(plan, f, grid))
                except flowmotion.FlowmotionError:
                    results.append(None)
        elif m == "auto":
            # auto may answer "no translation" (model rotation or none, T = 0):
            # its T is then that of its best alternative with a T (listed
            # when the data cannot tell them apart), and the answer counts in
            # "no_t"; no T at all is a failed trial
            r["no_t"] = np.zeros(n, bool)
            results = []
            for i, e in enumerate(_batch(plan, fields, m)):
                if e is not None and not e.has_translation:
                    r["no_t"][i] = True
                    e = next((a for a in e.alternatives if a.has_translation), None)
                results.append(None if e is None else (e.T, e.omega, False))
        else:
            results = [None if e is None else (e.T, e.omega, e.swapped)
                       for e in _batch(plan, fields, m)]
        r["seconds"] = time.perf_counter() - t0
        for i, res in enumerate(results):
            if res is None:
                r["failed"][i] = True
            else:
                r["T"][i], r["omega"][i], r["swapped"][i] = res
    return out


def summarise(r, T_true, omega_true):
    """Statistics of one method's trials ([EB] Table 1 columns and more)."""
    ok = ~r["failed"]
    Ts = r["T"][ok]
    n = int(ok.sum())
    row = {"trials": int(len(ok)), "failed": int((~ok).sum()),
           "swaps": int(r["swapped"][ok].sum()),
           "ms_per_trial": 1e3 * r["seconds"] / max(len(ok), 1)}
    if "no_t" in r:
        row["no_t"] = int(r["no_t"].sum())
    if n == 0:
        return row
    mean = Ts.mean(axis=0)
    mean_n = mean / np.linalg.norm(mean)
    dots = np.clip(Ts @ T_true / np.linalg.norm(Ts, axis=1), -1, 1)
    ang = np.degrees(np.arccos(dots))
    werr = np.linalg.norm(r["omega"][ok] - omega_true, axis=1)
    row.update({
        "mean": mean_n.tolist(), "error": float(np.linalg.norm(mean_n - T_true)),
        "angle_mean_deg": float(ang.mean()), "angle_median_deg": float(np.median(ang)),
        "angle_p90_deg": float(np.percentile(ang, 90)),
        "angle_rms_deg": float(math.sqrt(np.mean(ang ** 2))),
        "cov": (np.cov(Ts.T) if n > 1 else np.zeros((3, 3))).tolist(),
        "omega_error": float(werr.mean()),
    })
    return row


def _fields(scene, trials, rng, batch=250):
    for start in range(0, trials, batch):
        yield scene.trials(min(batch, trials - start), rng)


def run_configuration(ctx, scene, methods, trials, rng, sigma_known=True, **plan_options):
    """All trials of one scene through one plan; returns method -> summary."""
    if sigma_known and scene.sigma[0] > 0:
        plan_options["sigma_n"] = scene.sigma[0]
    grid = _Grid(scene.camera, scene.width, scene.height)
    total = None
    with ctx.plan(scene.width, scene.height, scene.camera, **plan_options) as plan:
        for fields in _fields(scene, trials, rng):
            part = run_trials(plan, fields, methods, grid)
            if total is None:
                total = part
            else:
                for m in methods:
                    for key in ("T", "omega", "swapped", "failed", "no_t"):
                        if key in part[m]:
                            total[m][key] = np.concatenate([total[m][key], part[m][key]])
                    total[m]["seconds"] += part[m]["seconds"]
    return {m: summarise(total[m], scene.T, scene.omega) for m in methods}


# ---------------------------------------------------------------------------
# output helpers
def _v(a, fmt="8.4f"):
    return " ".join(format(float(x), fmt) for x in a)


def _flat(row):
    out = {}
    for k, v in row.items():
        if isinstance(v, (list, tuple, np.ndarray)):
            arr = np.asarray(v, dtype=float)
            if arr.ndim == 1:
                for i, x in enumerate(arr):
                    out[f"{k}_{'xyz'[i]}"] = float(x)
            else:
                for i in range(3):
                    for j in range(3):
                        out[f"{k}_{'xyz'[i]}{'xyz'[j]}"] = float(arr[i][j])
        else:
            out[k] = v
    return out


def write_outputs(args, payload):
    if args.json:
        with atomic_write(args.json, "w") as fh:
            json.dump(payload, fh, indent=1)
        print(f"wrote {args.json}")
    if args.csv:
        rows = [_flat(r) for r in payload["rows"]]
        keys = []
        for r in rows:
            keys += [k for k in r if k not in keys]
        with atomic_write(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        print(f"wrote {args.csv}")


def _pyplot():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        return plt
    except ImportError:
        print("matplotlib is not installed: skipping the plot (pip install matplotlib)")
        return None


def _settings_line(depth, seed, sigma_known):
    return (f"depth: {synth.describe_depth(depth)}, one draw per configuration (seed {seed}); "
            f"noise: i.i.d. N(0, sigma^2) on u and v, sigma = rho * mean flow length ([EB] 2.1); "
            f"sigma {'known to' if sigma_known else 'estimated by'} unbiased/dithered")


def _label(m):
    return PAPER_NAMES.get(m, m)


# ---------------------------------------------------------------------------
def exp_table1(args):
    noises = args.noise or [0.05, 0.10]
    methods = args.methods or (SUBSPACE5 + [NOSWAP, "subspace-optimized", "bh-general",
                                            "bh-ml2"])
    ctx = flowmotion.default_context()
    t_start = time.perf_counter()
    rows = []
    base = synth.earnshaw_scene(depth=args.depth, rng=args.seed)
    print(f"[EB] Table 1: 64 x 64, f = 160 px, T = ({_v(base.T, '.4f')}), Omega = "
          f"({_v(base.omega, '.2f')}) rad/frame, {args.mask_size} x {args.mask_size} mask, "
          f"S = {args.spacing}, {args.trials} trials per noise level")
    print(_settings_line(args.depth, args.seed, args.sigma == "known"))
    for ci, rho in enumerate(noises):
        sc = synth.earnshaw_scene(depth=args.depth, rho=rho, rng=args.seed)
        res = run_configuration(ctx, sc, methods, args.trials,
                                np.random.default_rng((args.seed, 1 + ci)),
                                sigma_known=args.sigma == "known", spacing=args.spacing,
                                mask_size=args.mask_size)
        for m in methods:
            paper = PAPER_TABLE1.get(m, {}).get(round(rho, 4))
            row = {"experiment": "earnshaw-table1", "method": m, "noise": rho,
                   "sigma_px": sc.sigma[0], **res[m]}
            if paper:
                row.update({"paper_mean": list(paper[0]), "paper_error": paper[1],
                            "paper_swaps": paper[2]})
            rows.append(row)
    elapsed = time.perf_counter() - t_start
    hdr = (f"{'method':22s} {'noise':>5s} {'swaps':>5s}  {'mean T (ours)':>26s} {'Error':>7s}"
           f" | {'mean T (paper)':>26s} {'Error':>7s} {'swaps':>5s} | "
           f"{'angle mean/med/p90 deg':>22s} {'|dOmega|':>9s} {'ms/trial':>8s}")
    print("\n" + hdr + "\n" + "-" * len(hdr))
    for r in rows:
        sw = str(r["swaps"]) if r["method"] == "subspace-optimized" else "-"
        pm = _v(r["paper_mean"]) if "paper_mean" in r else " " * 26
        pe = f"{r['paper_error']:7.4f}" if "paper_error" in r else " " * 7
        ps = ("-" if r.get("paper_swaps") is None else str(r["paper_swaps"])) \
            if "paper_mean" in r else ""
        if "mean" not in r:
            print(f"{_label(r['method']):22s} {100 * r['noise']:4.0f}%  all trials failed")
            continue
        print(f"{_label(r['method']):22s} {100 * r['noise']:4.0f}% {sw:>5s}  {_v(r['mean'])} "
              f"{r['error']:7.4f} | {pm} {pe} {ps:>5s} | {r['angle_mean_deg']:6.2f} "
              f"{r['angle_median_deg']:6.2f} {r['angle_p90_deg']:6.2f}   {r['omega_error']:9.2e} "
              f"{r['ms_per_trial']:8.2f}" + (f"  ({r['failed']} failed)" if r["failed"] else ""))
    print("\nsample covariance of T (x 1e-2), rows x, y, z:")
    for r in rows:
        if "cov" in r:
            c = 100 * np.asarray(r["cov"])
            print(f"  {_label(r['method']):22s} {100 * r['noise']:3.0f}%  " +
                  " | ".join(_v(c[i], "8.4f") for i in range(3)))
    print(f"\ntotal {elapsed:.1f} s ({len(noises)} x {args.trials} trials, "
          f"{len(methods)} methods)")
    payload = {"experiment": "earnshaw-table1", "seconds": elapsed,
               "settings": {"trials": args.trials, "depth": args.depth, "seed": args.seed,
                            "sigma": args.sigma, "spacing": args.spacing,
                            "mask_size": args.mask_size, "noise": noises},
               "rows": rows}
    write_outputs(args, payload)
    if args.plot:
        plt = _pyplot()
        if plt is not None:
            fig, axes = plt.subplots(1, len(noises), figsize=(5.5 * len(noises), 4.2),
                                     squeeze=False)
            for ax, rho in zip(axes[0], noises):
                sel = [r for r in rows if r["noise"] == rho and "error" in r]
                xs = np.arange(len(sel))
                ax.bar(xs - 0.2, [max(r["error"], 1e-5) for r in sel], 0.4, label="ours")
                ax.bar(xs + 0.2, [r.get("paper_error", np.nan) for r in sel], 0.4,
                       label="[EB] Table 1")
                ax.set_xticks(xs, [_label(r["method"]).replace(" (Swapping)", "\n(swap)")
                                   for r in sel], rotation=45, ha="right", fontsize=8)
                ax.set_yscale("log")
                ax.set_ylabel("|normalised mean - T|")
                ax.set_title(f"{100 * rho:.0f}% noise, S = {args.spacing}, {args.trials} trials")
                ax.legend(fontsize=8)
            fig.suptitle(f"Bias of the mean translation estimate ([EB] 4.1); depth "
                         f"{args.depth}", fontsize=10)
            fig.tight_layout()
            save_figure(fig, args.plot, dpi=110)
            print(f"wrote {args.plot}")
    return payload


def _tangent_ratio(cov, bound):
    """Eigenvalues of B^-1/2 S B^-1/2 on the tangent plane of the truth:
    all >= 1 when S is above the bound in the PSD sense."""
    P = bound.basis
    L = np.linalg.cholesky(P.T @ bound.T @ P)
    Li = np.linalg.inv(L)
    return np.linalg.eigvalsh(Li @ (P.T @ np.asarray(cov) @ P) @ Li.T)


def exp_table23(args):
    rho = (args.noise or [0.05])[0]
    methods = args.methods or (SUBSPACE5 + ["subspace-optimized", NOSWAP, "bh-general",
                                            "bh-ml2"])
    ctx = flowmotion.default_context()
    t_start = time.perf_counter()
    sc = synth.earnshaw_scene(depth=args.depth, rho=rho, rng=args.seed)
    sigma = sc.sigma[0]
    print(f"[EB] Tables 2 and 3: 64 x 64, f = 160 px, {args.mask_size} x {args.mask_size} mask, "
          f"S = {args.spacing}, {100 * rho:g}% noise (sigma = {sigma:.3f} px), "
          f"{args.trials} trials")
    print(_settings_line(args.depth, args.seed, args.sigma == "known"))
    t0 = time.perf_counter()
    st = analysis.ConstraintStatistics(sc.clean, sc.camera, sigma, mask_size=args.mask_size,
                                       spacing=args.spacing, T=sc.T)
    preds = {}
    for m in methods:
        short = m[len("subspace-"):] if m.startswith("subspace-") else None
        if short in analysis.SUBSPACE_PREDICTED:
            preds[m] = st.predict(short)
    bound = analysis.crlb(sc.camera, sc.width, sc.height, sc.T, sc.omega, sc.depth, sigma)
    t_pred = time.perf_counter() - t0
    res = run_configuration(ctx, sc, methods, args.trials, np.random.default_rng((args.seed, 1)),
                            sigma_known=args.sigma == "known", spacing=args.spacing,
                            mask_size=args.mask_size)
    rows = []
    for m in methods:
        row = {"experiment": "earnshaw-table2-3", "method": m, "noise": rho, "sigma_px": sigma,
               **res[m]}
        if m in preds:
            row["pred_mean"] = preds[m].mean.tolist()
            row["pred_cov"] = preds[m].cov.tolist()
        if "cov" in row:
            row["crlb_ratio_eigs"] = _tangent_ratio(row["cov"], bound).tolist()
        pp = PAPER_TABLE2.get(m)
        if pp:
            if pp[0]:
                row["paper_pred_mean"] = list(pp[0])
            row["paper_sim_mean"] = list(pp[1])
        pc = PAPER_TABLE3.get(m)
        if pc:
            if pc[0]:
                row["paper_pred_cov_1e2"] = [list(r) for r in pc[0]]
            row["paper_sim_cov_1e2"] = [list(r) for r in pc[1]]
        rows.append(row)
    rows.append({"experiment": "earnshaw-table2-3", "method": "crlb", "noise": rho,
                 "sigma_px": sigma, "cov": bound.T.tolist(), "omega_bound": bound.omega.tolist(),
                 "rms_angle_deg": bound.rms_angle_deg,
                 "paper_cov_1e2": [list(r) for r in PAPER_CRLB]})
    elapsed = time.perf_counter() - t_start
    print(f"\nTable 2: mean translation estimate (normalised). Ideal {_v(sc.T)}")
    print(f"{'method':20s} {'':2s} {'ours':>26s}   {'paper':>26s}")
    for r in rows[:-1]:
        if "mean" not in r:
            continue
        pm = r.get("paper_pred_mean")
        if "pred_mean" in r or pm:
            print(f"{_label(r['method']):20s} P  " +
                  (_v(r["pred_mean"]) if "pred_mean" in r else " " * 26) + "   " +
                  (_v(pm) if pm else ""))
        ps = r.get("paper_sim_mean")
        print(f"{_label(r['method']):20s} S  {_v(r['mean'])}   " + (_v(ps) if ps else ""))
    print("\nTable 3: covariance of T (x 1e-2); predicted | simulated | paper predicted | "
          "paper simulated")
    for r in rows[:-1]:
        if "cov" not in r:
            continue
        blocks = [100 * np.asarray(r["pred_cov"]) if "pred_cov" in r else None,
                  100 * np.asarray(r["cov"]),
                  np.asarray(r["paper_pred_cov_1e2"]) if "paper_pred_cov_1e2" in r else None,
                  np.asarray(r["paper_sim_cov_1e2"]) if "paper_sim_cov_1e2" in r else None]
        for i in range(3):
            name = _label(r["method"]) if i == 0 else ""
            print(f"  {name:20s} " + " | ".join(
                _v(b[i], "7.4f") if b is not None else " " * 23 for b in blocks))
    cr = 100 * bound.T
    print("\nconstrained CRLB (x 1e-2): ours (unbiased estimators, Gorman & Hero, depths "
          "eliminated) | paper (for the unbiasing method's mean)")
    for i in range(3):
        print(f"  {'':20s} {_v(cr[i], '7.4f')} | {_v(PAPER_CRLB[i], '7.4f')}")
    print(f"  CRLB rms angle {bound.rms_angle_deg:.3f} deg; Omega bound std "
          f"{_v(np.sqrt(np.diag(bound.omega)), '.2e')} rad/frame")
    print("\nsimulated covariance against the CRLB on the tangent plane (eigenvalues of "
          "B^-1/2 S B^-1/2; >= 1 means above the bound):")
    for r in rows[:-1]:
        if "crlb_ratio_eigs" in r:
            e = r["crlb_ratio_eigs"]
            print(f"  {_label(r['method']):20s} {e[0]:8.3f} {e[1]:8.3f}   (Error "
                  f"{r['error']:.4f}, {r['ms_per_trial']:.2f} ms/trial)")
    print(f"\nprediction {t_pred:.2f} s, total {elapsed:.1f} s")
    payload = {"experiment": "earnshaw-table2-3", "seconds": elapsed,
               "settings": {"trials": args.trials, "depth": args.depth, "seed": args.seed,
                            "sigma": args.sigma, "spacing": args.spacing,
                            "mask_size": args.mask_size, "noise": rho},
               "rows": rows}
    write_outputs(args, payload)
    if args.plot:
        plt = _pyplot()
        if plt is not None:
            fig, ax = plt.subplots(figsize=(8, 4.2))
            sel = [r for r in rows[:-1] if "cov" in r]
            xs = np.arange(len(sel))
            tr = [np.trace(np.asarray(r["cov"])) for r in sel]
            pt = [np.trace(np.asarray(r["pred_cov"])) if "pred_cov" in r else np.nan for r in sel]
            ax.bar(xs - 0.2, tr, 0.4, label="simulated")
            ax.bar(xs + 0.2, pt, 0.4, label="predicted ([EB] 3)")
            ax.axhline(np.trace(bound.T), color="k", ls="--", label="constrained CRLB")
            ax.set_xticks(xs, [_label(r["method"]) for r in sel], rotation=30, ha="right")
            ax.set_yscale("log")
            ax.set_ylabel("trace of Cov(T)")
            ax.set_title(f"S = {args.spacing}, {100 * rho:g}% noise, {args.trials} trials, "
                         f"depth {args.depth}", fontsize=10)
            ax.legend(fontsize=8)
            fig.tight_layout()
            save_figure(fig, args.plot, dpi=110)
            print(f"wrote {args.plot}")
    return payload


PURE_TRANSLATION = {"bh-translation", "bh-translation-wz", "bh-translation-uv", "bh-lagrange"}


def auto_versus_best(rows, methods):
    """Per configuration: auto's RMS angular error over that of the best
    fixed method (the lowest RMS among the others run). Returns a list of
    dicts (size, fov, T_angle_deg, noise, auto, best, best_method, ratio,
    no_t)."""
    out = []
    keys = sorted({(r["size"], r["fov"], r["T_angle_deg"], r["noise"]) for r in rows})
    for key in keys:
        sel = {r["method"]: r for r in rows
               if (r["size"], r["fov"], r["T_angle_deg"], r["noise"]) == key}
        if "auto" not in sel or sel["auto"].get("angle_rms_deg") is None:
            continue
        fixed = [(sel[m]["angle_rms_deg"], m) for m in methods
                 if m != "auto" and m in sel and sel[m].get("angle_rms_deg") is not None]
        if not fixed:
            continue
        best, bm = min(fixed)
        a = sel["auto"]["angle_rms_deg"]
        out.append({"size": key[0], "fov": key[1], "T_angle_deg": key[2], "noise": key[3],
                    "auto": a, "best": best, "best_method": bm,
                    "ratio": a / best if best > 0 else math.inf,
                    "no_t": sel["auto"].get("no_t", 0), "trials": sel["auto"]["trials"]})
    return out


def exp_noise_sweep(args):
    levels = args.noise or [0.01, 0.02, 0.05, 0.1, 0.2, 0.3]
    methods = args.methods or [m for m in flowmotion.METHODS if m != "bh-rotation"]
    omega = np.asarray(args.omega, float)
    ctx = flowmotion.default_context()
    t_start = time.perf_counter()
    rows = []
    pure = PURE_TRANSLATION
    sizes = args.size or [64, 30]
    print(f"noise sweep: {', '.join(f'{n} x {n}' for n in sizes)} px, Omega = "
          f"({_v(omega, '.3f')}) rad/frame, {args.mask_size} x {args.mask_size} mask, "
          f"S = {args.spacing}, {args.trials} trials per point")
    print(_settings_line(args.depth, args.seed, args.sigma == "known"))
    if np.any(omega != 0):
        print("(*: assumes Omega = 0, so its error here includes the unmodelled rotation)")
    if "auto" in methods:
        print("(auto: when it answers a model without translation (rotation, none), its T is "
              "that of its best listed alternative with one; 'no T' counts those answers)")
    ci = 0
    for size in sizes:
        for fov in args.fov:
            cam = flowmotion.Camera.from_fov(size, size, fov)
            for ang in args.angles:
                T = np.array([-math.sin(math.radians(ang)), 0.0, math.cos(math.radians(ang))])
                for rho in levels:
                    ci += 1
                    sc = synth.scene(size, size, cam, T=T, omega=omega, depth=args.depth,
                                     rho=rho, rng=args.seed)
                    res = run_configuration(ctx, sc, methods, args.trials,
                                            np.random.default_rng((args.seed, ci)),
                                            sigma_known=args.sigma == "known",
                                            spacing=args.spacing, mask_size=args.mask_size)
                    rms = None
                    if sc.sigma[0] > 0:
                        rms = analysis.crlb(cam, sc.width, sc.height, sc.T, sc.omega,
                                            sc.depth, sc.sigma[0]).rms_angle_deg
                    base = {"experiment": "noise-sweep", "size": size, "fov": fov,
                            "T_angle_deg": ang, "noise": rho, "sigma_px": sc.sigma[0]}
                    for m in methods:
                        rows.append({**base, "method": m, **res[m]})
                    rows.append({**base, "method": "crlb", "angle_rms_deg": rms})
                    if args.progress:
                        print(f"  [{size} px, FOV {fov:g}, T {ang:g} deg, noise {rho:g}: "
                              f"{time.perf_counter() - t_start:.0f} s]", flush=True)
    elapsed = time.perf_counter() - t_start
    for key, title in (("angle_rms_deg", "RMS angular error (deg), beside the CRLB's"),
                       ("error", "bias: |normalised mean - T| (the Error column of [EB] Table 1)")):
        print(f"\n{title}")
        for size in sizes:
            for fov in args.fov:
                for ang in args.angles:
                    print(f"  {size} x {size} px, FOV {fov:g} deg, T {ang:g} deg off-axis; noise " +
                          " ".join(f"{100 * r:7.0f}%" for r in levels))
                    for m in methods + (["crlb"] if key == "angle_rms_deg" else []):
                        vals = []
                        for rho in levels:
                            r = next(r for r in rows if r["method"] == m and r["size"] == size
                                     and r["fov"] == fov and r["T_angle_deg"] == ang
                                     and r["noise"] == rho)
                            v = r.get(key)
                            vals.append("    fail" if v is None else f"{v:8.4f}")
                        name = ("CRLB (rms)" if m == "crlb" else m) + (
                            "*" if m in pure and np.any(omega != 0) else "")
                        print(f"    {name:22s}" + " ".join(vals))
    comparison = auto_versus_best(rows, methods) if "auto" in methods else []
    if comparison:
        print("\nauto against the best fixed method (RMS angular error, deg; ratio > 1.10 "
              "marked !)")
        print(f"  {'size':>4s} {'FOV':>4s} {'T':>6s} {'noise':>6s} {'auto':>8s} {'best':>8s}  "
              f"{'ratio':>6s}  {'no T':>5s}  best method")
        for c in comparison:
            mark = "!" if c["ratio"] > 1.10 else " "
            print(f"  {c['size']:4d} {c['fov']:4g} {c['T_angle_deg']:6.2f} "
                  f"{100 * c['noise']:5.0f}% {c['auto']:8.3f} {c['best']:8.3f}  "
                  f"{c['ratio']:6.2f}{mark} {c['no_t']:5d}  {c['best_method']}")
    print(f"\ntotal {elapsed:.1f} s")
    payload = {"experiment": "noise-sweep", "seconds": elapsed,
               "settings": {"trials": args.trials, "depth": args.depth, "seed": args.seed,
                            "sigma": args.sigma, "spacing": args.spacing,
                            "mask_size": args.mask_size, "noise": levels, "fov": args.fov,
                            "angles": args.angles, "omega": omega.tolist(), "size": sizes},
               "rows": rows, "auto_versus_best": comparison}
    write_outputs(args, payload)
    if args.plot:
        plt = _pyplot()
        if plt is not None:
            panels = [(size, ang) for size in sizes for ang in args.angles]
            fig, axes = plt.subplots(len(panels), len(args.fov), squeeze=False,
                                     figsize=(5.2 * len(args.fov), 4.0 * len(panels)),
                                     sharex=True)
            for i, (size, ang) in enumerate(panels):
                for j, fov in enumerate(args.fov):
                    ax = axes[i][j]
                    colours = plt.get_cmap("tab20").colors
                    for k, m in enumerate(methods + ["crlb"]):
                        sel = [r for r in rows if r["method"] == m and r["fov"] == fov
                               and r["T_angle_deg"] == ang and r["size"] == size]
                        ys = [np.nan if r.get("angle_rms_deg") is None else r["angle_rms_deg"]
                              for r in sel]
                        if m == "crlb":
                            style = dict(color="k", ls="--", lw=1.5)
                        elif m == "auto":
                            style = dict(color="k", marker="s", ms=4, lw=2)
                        else:
                            style = dict(color=colours[(2 * k) % 20 + (2 * k) // 20], marker="o",
                                         ms=3, lw=1, ls=":" if m in pure and np.any(omega != 0)
                                         else "-")
                        ax.plot([100 * r["noise"] for r in sel], ys, label=(
                            "CRLB" if m == "crlb" else m + ("*" if m in pure and
                                                         np.any(omega != 0) else "")), **style)
                    ax.set_xscale("log")
                    ax.set_yscale("log")
                    ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v:g}"))
                    ax.set_title(f"{size} px, FOV {fov:g} deg, T {ang:g} deg off-axis",
                                 fontsize=10)
                    ax.set_xlabel("noise, % of mean flow length")
                    ax.set_ylabel("RMS angular error (deg)")
            axes[0][-1].legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            fig.suptitle(f"depth {args.depth}, Omega = ({_v(omega, 'g')}), {args.trials} trials "
                         "per point" + ("; *: assumes Omega = 0" if np.any(omega != 0) else ""),
                         fontsize=9)
            fig.tight_layout()
            save_figure(fig, args.plot, dpi=110)
            print(f"wrote {args.plot}")
    return payload

# ---------------------------------------------------------------------------
# Calibration of the covariance (issue 11 item 2)
CHI2_2_95 = 5.991   # chi-square, 2 degrees of freedom: the 95% quantile
CHI2_2_50 = 1.386   # ... and the median
# (FOV deg, T off-axis deg, noise kind, rho): a half fraction of the 2^4
# design, each FOV x angle pair with both noise kinds and both levels
CALIBRATION_SCENES = ((30, 0, "gauss", 0.01), (30, 30, "laplace", 0.05),
                      (60, 0, "laplace", 0.01), (60, 30, "gauss", 0.05),
                      (30, 0, "laplace", 0.05), (30, 30, "gauss", 0.01),
                      (60, 0, "gauss", 0.05), (60, 30, "laplace", 0.01))
# the methods whose 95% cone the issue asks to hold the truth in 93-97%
CALIBRATED = tuple(m for m in ("auto", "bh-ml2", "subspace-whitened", "subspace-optimized")
                   if m in flowmotion.METHODS)


def _chi2_2k_cdf(x, k):
    """P(chi-square with 2k degrees of freedom <= x)."""
    term, tot = 1.0, 1.0
    for j in range(1, k):
        term *= (x / 2) / j
        tot += term
    return 1.0 - math.exp(-x / 2) * tot


def noncentral_coverage(lam, x=CHI2_2_95):
    """P(chi'^2_2(lam) <= x): the coverage of the cone when the estimate is
    off by a bias b with b^T C^-1 b = lam (Poisson mixture of central
    chi-squares)."""
    tot, w, k = 0.0, math.exp(-lam / 2), 0
    while k < 400:
        tot += w * _chi2_2k_cdf(x, k + 1)
        k += 1
        w *= (lam / 2) / k
        if k > lam and w < 1e-12:
            break
    return tot


def cone_statistic(m, T_true, bias=None):
    """d^T C_TT^-1 d for one estimate m (a Motion): d = the gnomonic
    coordinates of the true T in the tangent plane of the estimate
    (Motion.tangent's columns), C_TT = Motion.cov[:2, :2]. ``bias``: a
    3-vector (predicted mean - truth) removed first. inf when the estimate
    is on the wrong hemisphere or carries no usable covariance."""
    E, C = m.tangent, m.cov
    if E is None or C is None:
        return math.inf
    T = np.asarray(m.T, float)
    c = float(T @ T_true)
    if not c > 0:
        return math.inf
    d = E.T @ T_true / c
    if bias is not None:
        d = d + E.T @ bias
    Ctt = np.asarray(C, float)[:2, :2]
    try:
        return float(d @ np.linalg.solve(Ctt, d))
    except np.linalg.LinAlgError:
        return math.inf


def calibration_scene(fov, angle, kind, rho, trials, seed, *, size=64, methods=None,
                      omega=(-0.05, 0.0, -0.1), depth="uniform:2:4", spacing=8, mask_size=7,
                      ctx=None, predict_bias=True):
    """``trials`` noisy copies of one scene (one depth draw, fresh noise per
    trial; ``kind`` "gauss" or "laplace" with the std sigma = rho x mean flow
    length on u and v) through every method. Returns (scene, rows): a row
    per method with the coverage of the 95% and 50% cones, the mean
    reported T_sigma_deg, the rms actual angular error and, for
    subspace-whitened, the predicted bias of [EB] 3.5 (flowmotion.analysis,
    Gaussian noise of the same sigma) and the coverage with it removed."""
    ctx = ctx or flowmotion.default_context()
    methods = list(methods or [m for m in flowmotion.METHODS if m != "bh-rotation"])
    cam = flowmotion.Camera.from_fov(size, size, fov)
    a = math.radians(angle)
    T = np.array([-math.sin(a), 0.0, math.cos(a)])
    sc = synth.scene(size, size, cam, T=T, omega=omega, depth=depth, rho=rho, rng=seed)
    sig = float(sc.sigma[0])
    rng = np.random.default_rng((seed, int(fov), int(angle), kind == "laplace", int(1e4 * rho)))
    bias = None
    if predict_bias and "subspace-whitened" in methods:
        pred = analysis.predict(sc.clean, cam, sig, "whitened", T=sc.T, spacing=spacing,
                                mask_size=mask_size)
        bias = pred.mean - sc.T
    stats = {m: [] for m in methods}
    sds = {m: [] for m in methods}
    errs = {m: [] for m in methods}
    stats_b = []
    t_used = {m: 0.0 for m in methods}
    with ctx.plan(size, size, cam, spacing=spacing, mask_size=mask_size) as plan:
        for start in range(0, trials, 100):
            n = min(100, trials - start)
            if kind == "gauss":
                noise = rng.standard_normal((n,) + sc.clean.shape) * sig
            elif kind == "laplace":
                noise = rng.laplace(0.0, sig / math.sqrt(2), (n,) + sc.clean.shape)
            else:
                raise ValueError(f"noise kind must be 'gauss' or 'laplace', got {kind!r}")
            fields = (sc.clean + noise).astype(np.float32)
            for meth in methods:
                t0 = time.perf_counter()
                res = _batch(plan, fields, meth)
                t_used[meth] += time.perf_counter() - t0
                for r in res:
                    if r is None:
                        stats[meth].append(math.inf)
                        sds[meth].append(math.nan)
                        errs[meth].append(math.nan)
                        continue
                    stats[meth].append(cone_statistic(r, sc.T))
                    sds[meth].append(r.T_sigma_deg)
                    errs[meth].append(math.degrees(math.acos(min(1.0, max(-1.0, float(
                        np.asarray(r.T) @ sc.T))))))
                    if meth == "subspace-whitened" and bias is not None:
                        stats_b.append(cone_statistic(r, sc.T, bias))
    rows = []
    for meth in methods:
        st = np.array(stats[meth])
        sd = np.array(sds[meth])
        er = np.array(errs[meth])
        ok = np.isfinite(er)
        row = {"experiment": "calibration", "method": meth, "fov": fov, "T_angle_deg": angle,
               "noise_kind": kind, "noise": rho, "sigma_px": sig, "trials": trials,
               "failed": int((~ok).sum()), "coverage95": float(np.mean(st <= CHI2_2_95)),
               "coverage50": float(np.mean(st <= CHI2_2_50)),
               "T_sigma_deg_rms": float(np.sqrt(np.nanmean(sd ** 2))) if ok.any() else None,
               "angle_rms_deg": float(np.sqrt(np.nanmean(er ** 2))) if ok.any() else None,
               "ms_per_trial": 1e3 * t_used[meth] / trials}
        if meth == "subspace-whitened" and bias is not None:
            E = analysis.tangent_basis(sc.T)
            b = E.T @ bias
            # the bias against the reported covariance's mean size: lam = b^T C^-1 b
            # with C ~ (T_sigma rms)^2 / 2 I (the reported cone's average)
            s2 = (math.radians(row["T_sigma_deg_rms"]) ** 2 / 2 if row["T_sigma_deg_rms"]
                  else math.nan)
            lam = float(b @ b / s2) if s2 > 0 else math.nan
            row.update({"bias_deg": math.degrees(float(np.linalg.norm(b))),
                        "bias_lambda": lam,
                        "coverage95_bias_predicted": noncentral_coverage(lam)
                        if math.isfinite(lam) else None,
                        "coverage95_bias_removed": float(np.mean(np.array(stats_b) <= CHI2_2_95)),
                        "coverage50_bias_removed": float(np.mean(np.array(stats_b) <= CHI2_2_50))})
        rows.append(row)
    return sc, rows


def exp_calibration(args):
    methods = args.methods or [m for m in flowmotion.METHODS if m != "bh-rotation"]
    omega = np.asarray(args.omega, float)
    args.size = args.size[0] if args.size else 64  # one side for every scene
    ctx = flowmotion.default_context()
    t_start = time.perf_counter()
    rows = []
    print(f"calibration of Motion.cov: {args.size} x {args.size} px, Omega = "
          f"({_v(omega, '.3f')}) rad/frame, depth {synth.describe_depth(args.depth)} (one draw "
          f"per scene, seed {args.seed}), {args.trials} trials per scene, sigma estimated by "
          "every method")
    print(f"coverage = the fraction of trials whose 95% cone (d^T C_TT^-1 d <= {CHI2_2_95}) "
          f"holds the true T; binomial sd at 95%: "
          f"{100 * math.sqrt(0.95 * 0.05 / args.trials):.1f} points")
    for fov, ang, kind, rho in CALIBRATION_SCENES[:args.scenes]:
        sc, part = calibration_scene(fov, ang, kind, rho, args.trials, args.seed,
                                     size=args.size, methods=methods, omega=tuple(omega),
                                     depth=args.depth, spacing=args.spacing,
                                     mask_size=args.mask_size, ctx=ctx)
        rows += part
        print(f"\nFOV {fov} deg, T {ang} deg off-axis, {kind} noise {100 * rho:g}% "
              f"(sigma {sc.sigma[0]:.3f} px)")
        print(f"    {'method':22s} {'cov95':>6s} {'cov50':>6s} {'T_sigma':>8s} {'rms err':>8s}"
              f" {'ratio':>6s} {'fail':>5s}")
        for r in part:
            ratio = (r["angle_rms_deg"] / r["T_sigma_deg_rms"]
                     if r["T_sigma_deg_rms"] else math.nan)
            mark = " *" if r["method"] in CALIBRATED else ""
            print(f"    {r['method'] + mark:22s} {100 * r['coverage95']:6.1f} "
                  f"{100 * r['coverage50']:6.1f} {r['T_sigma_deg_rms'] or math.nan:8.4f} "
                  f"{r['angle_rms_deg'] or math.nan:8.4f} {ratio:6.2f} {r['failed']:5d}")
            if "bias_deg" in r:
                print(f"      whitened: predicted bias ([EB] 3.5) {r['bias_deg']:.4f} deg, "
                      f"lambda {r['bias_lambda']:.3f} -> predicted coverage "
                      f"{100 * r['coverage95_bias_predicted']:.1f}%; with the bias removed "
                      f"{100 * r['coverage95_bias_removed']:.1f}% (50%: "
                      f"{100 * r['coverage50_bias_removed']:.1f}%)")
    elapsed = time.perf_counter() - t_start
    print("\n* the methods the issue asks to be calibrated (93-97%); cov95 / cov50: coverage of "
          "the 95% / 50% cones (%); T_sigma: rms reported T_sigma_deg; rms err: rms angle to the "
          "true T (deg); ratio = rms err / T_sigma (1 when calibrated)")
    print(f"total {elapsed:.1f} s")
    payload = {"experiment": "calibration", "seconds": elapsed,
               "settings": {"trials": args.trials, "depth": args.depth, "seed": args.seed,
                            "spacing": args.spacing, "mask_size": args.mask_size,
                            "omega": omega.tolist(), "size": args.size,
                            "scenes": [list(s) for s in CALIBRATION_SCENES[:args.scenes]]},
               "rows": rows}
    write_outputs(args, payload)
    if args.plot:
        plt = _pyplot()
        if plt is not None:
            scenes = CALIBRATION_SCENES[:args.scenes]
            fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(scenes) + 3), 4.2))
            ax.axhspan(93, 97, color="0.9", label="93-97%")
            colours = plt.get_cmap("tab20").colors
            for k, meth in enumerate(methods):
                ys = [100 * next(r["coverage95"] for r in rows if r["method"] == meth and
                                 (r["fov"], r["T_angle_deg"], r["noise_kind"], r["noise"]) == sc)
                      for sc in scenes]
                ax.plot(range(len(scenes)), ys, marker="o" if meth in CALIBRATED else ".",
                        lw=2 if meth in CALIBRATED else 0.8, color=colours[k % 20], label=meth)
            ax.set_xticks(range(len(scenes)))
            ax.set_xticklabels([f"FOV {f}\nT {a} deg\n{kd} {100 * r:g}%"
                                for f, a, kd, r in scenes], fontsize=7)
            ax.set_ylabel("95% cone holds the true T (% of trials)")
            ax.set_title(f"Calibration of Motion.cov: {args.size} x {args.size} px, "
                         f"{args.trials} trials per scene", fontsize=10)
            ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
            fig.tight_layout()
            save_figure(fig, args.plot, dpi=110)
            print(f"wrote {args.plot}")
    return payload


def exp_yosemite(args):
    """[EB] Table 4 on Yosemite: see flowmotion.yosemite."""
    from . import yosemite

    payload = yosemite.run(args)
    write_outputs(args, payload)
    return payload


def exp_yosemite_pairs(args):
    """Issue 11's done-when: each consecutive pair of the Yosemite frames ->
    horn_schunck (defaults) -> estimate on the full frame with each method
    (default auto; the fixed ones robust Tukey): the angle to the data
    README's T and T_sigma_deg."""
    from . import flow as fmflow
    from . import io as fio
    from . import yosemite

    frames = sorted((yosemite.find_data(args.data) / "frames").glob("yos*.pgm"))
    if len(frames) < 2:
        raise SystemExit("the Yosemite frames (frames/yos*.pgm) were not found")
    cam = flowmotion.Camera(324.2, 324.2, 157.5, 125.5)
    T_ref = np.array([-0.0046, -0.1721, 0.9851])
    T_ref /= np.linalg.norm(T_ref)
    methods = args.methods or ["auto"]
    ctx = flowmotion.default_context()
    rows = []
    t0 = time.perf_counter()
    for a, b in zip(frames[:-1], frames[1:]):
        flow = fmflow.horn_schunck(fio.read_gray(a), fio.read_gray(b), context=ctx)
        with ctx.plan(flow.shape[1], flow.shape[0], cam) as plan:
            for m in methods:
                est = plan.estimate(flow, method=m, robust=None if m == "auto" else "tukey")
                err = math.degrees(math.acos(min(1.0, abs(float(np.dot(est.T, T_ref))))))
                rows.append({"pair": f"{a.stem}->{b.stem}", "method": m, "model": est.model,
                             "error_deg": err, "T_sigma_deg": est.T_sigma_deg,
                             "sigma_px": est.sigma_px, "kappa": est.kappa})
                print(f"{a.stem} -> {b.stem}  {m:18s} error {err:6.3f} deg  T_sigma_deg "
                      f"{est.T_sigma_deg:6.3f}  model {est.model}  kappa {est.kappa:.0f}",
                      flush=True)
    summary = {}
    for m in methods:
        e = np.array([r["error_deg"] for r in rows if r["method"] == m])
        p9 = [r["error_deg"] for r in rows if r["method"] == m and r["pair"] == "yos09->yos10"]
        summary[m] = {"median": float(np.median(e)), "max": float(e.max()),
                      "pair_09_10": p9[0] if p9 else None}
        print(f"{m}: median {summary[m]['median']:.3f} deg, largest {summary[m]['max']:.3f}"
              + (f", pair 09 -> 10 {p9[0]:.3f}" if p9 else ""))
    payload = {"experiment": "yosemite-pairs", "seconds": time.perf_counter() - t0,
               "rows": rows, "summary": summary}
    write_outputs(args, payload)
    return payload


MODELS = ("none", "rotation", "translation", "general")


def model_choice_fields(model, fov, rho, trials, seed, size=64, depth="uniform:2:4",
                        T=(-0.4472136, 0.0, 0.8944272), omega=(-0.05, 0.0, -0.1)):
    """``trials`` noisy fields of one true motion model on a seeded scene:
    "none" (zero flow), "rotation" (Omega only), "translation" (T only) or
    "general" (both; T 26.6 deg off the axis, Omega of [EB] 4.1). The noise
    (Gaussian, on u and v) has the same sigma for every model: rho x the
    mean flow length of the general motion. Returns (camera, true T or
    None, sigma, float32 fields)."""
    cam = flowmotion.Camera.from_fov(size, size, fov)
    zr = synth.parse_depth(depth)(cam, size, size, np.random.default_rng(seed))
    general = synth.motion_field(cam, size, size, T, omega, zr)
    sigma = rho * float(np.hypot(general[..., 0], general[..., 1]).mean())
    zero = (0.0, 0.0, 0.0)
    clean = {"none": np.zeros_like(general),
             "rotation": synth.motion_field(cam, size, size, zero, omega, zr),
             "translation": synth.motion_field(cam, size, size, T, zero, zr),
             "general": general}[model]
    rng = np.random.default_rng((seed, MODELS.index(model), int(fov), int(1e4 * rho)))
    fields = (clean + rng.standard_normal((trials,) + clean.shape) * sigma).astype(np.float32)
    return cam, (np.asarray(T) if model in ("translation", "general") else None), sigma, fields


def exp_model_choice(args):
    """auto's model choice (issue 11 item 1): the confusion matrix of the
    true model (none, rotation, translation, general) against auto's answer,
    per field of view and noise level; of the wrong answers, how many are
    flagged ambiguous with the true model among the alternatives; the angle
    to the true T when the answer has one."""
    levels = args.noise or [0.01, 0.05, 0.2]
    ctx = flowmotion.default_context()
    size = args.size[0] if args.size else 64
    t0 = time.perf_counter()
    rows = []
    print(f"model choice of auto: {size} x {size} px, depth {synth.describe_depth(args.depth)}, "
          f"{args.trials} trials per true model; noise sigma = rho x the mean flow of the "
          f"general motion (the same for every model)")
    for fov in args.fov:
        for rho in levels:
            print(f"\nFOV {fov:g} deg, noise {100 * rho:g}%: true model -> answers "
                  f"({' / '.join(MODELS)}), rms angle of T when answered with one")
            for model in MODELS:
                cam, T, sigma, fields = model_choice_fields(model, fov, rho, args.trials,
                                                            args.seed, size, args.depth)
                counts = dict.fromkeys(MODELS, 0)
                errs = []
                named = 0  # wrong answers flagged ambiguous with the true model an alternative
                with ctx.plan(size, size, cam) as plan:
                    for f in fields:
                        m = plan.estimate(f, method="auto")
                        counts[m.model] += 1
                        if m.model != model and m.ambiguous and \
                                any(a.model == model for a in m.alternatives):
                            named += 1
                        if T is not None and m.has_translation:
                            errs.append(math.degrees(math.acos(min(1.0, abs(float(
                                np.dot(m.T, T) / np.linalg.norm(T)))))))
                rms = float(np.sqrt(np.mean(np.square(errs)))) if errs else None
                rows.append({"experiment": "model-choice", "fov": fov, "noise": rho,
                             "sigma_px": sigma, "true_model": model, "trials": args.trials,
                             **{f"answered_{k}": v for k, v in counts.items()},
                             "correct": counts[model] / args.trials,
                             "wrong_but_named": named, "T_rms_deg": rms})
                wrong = args.trials - counts[model]
                print(f"    {model:12s} " + " ".join(f"{counts[k]:4d}" for k in MODELS) +
                      f"   correct {100 * counts[model] / args.trials:5.1f}%" +
                      (f" (wrong: {named} of {wrong} flagged ambiguous with it an alternative)"
                       if wrong else "") +
                      (f"   T rms {rms:.3f} deg" if rms is not None else ""), flush=True)
    elapsed = time.perf_counter() - t0
    print(f"total {elapsed:.1f} s")
    payload = {"experiment": "model-choice", "seconds": elapsed,
               "settings": {"trials": args.trials, "size": size, "depth": args.depth,
                            "seed": args.seed, "fov": args.fov, "noise": levels},
               "rows": rows}
    write_outputs(args, payload)
    if args.plot:
        plt = _pyplot()
        if plt is not None:
            confs = sorted({(r["fov"], r["noise"]) for r in rows})
            fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(confs) + 3), 4.0))
            width = 0.8 / len(MODELS)
            for k, model in enumerate(MODELS):
                ys = [100 * next(r["correct"] for r in rows if r["true_model"] == model and
                                 (r["fov"], r["noise"]) == c) for c in confs]
                ax.bar([i + (k - 1.5) * width for i in range(len(confs))], ys, width,
                       label=f"true {model}")
            ax.set_xticks(range(len(confs)))
            ax.set_xticklabels([f"FOV {f:g}\n{100 * n:g}%" for f, n in confs], fontsize=7)
            ax.set_ylabel("auto answers the true model (% of trials)")
            ax.set_ylim(0, 105)
            ax.set_title(f"Model choice of auto: {size} x {size} px, "
                         f"{synth.describe_depth(args.depth)}", fontsize=9)
            ax.legend(fontsize=7, loc="lower left")
            fig.tight_layout()
            save_figure(fig, args.plot, dpi=110)
            print(f"wrote {args.plot}")
    return payload


EXPERIMENTS = {"earnshaw-table1": exp_table1, "earnshaw-table2-3": exp_table23,
               "noise-sweep": exp_noise_sweep, "yosemite": exp_yosemite,
               "yosemite-pairs": exp_yosemite_pairs,
               "calibration": exp_calibration, "model-choice": exp_model_choice}
DEFAULTS = {"earnshaw-table1": {"trials": 1000, "spacing": 8},
            "earnshaw-table2-3": {"trials": 1000, "spacing": 4},
            "noise-sweep": {"trials": 200, "spacing": 8},
            "yosemite": {"trials": 2, "spacing": 32},
            "yosemite-pairs": {"trials": 2, "spacing": 8},
            "calibration": {"trials": 500, "spacing": 8},
            "model-choice": {"trials": 50, "spacing": 8}}


def _floats(text):
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")


def _ints(text):
    try:
        vals = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}")
    if not vals or any(v < 8 for v in vals):
        raise argparse.ArgumentTypeError(f"expected image sides of at least 8 pixels, got {text!r}")
    return vals


def _methods(text):
    ms = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in ms if m not in flowmotion.METHODS and m != NOSWAP]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown method(s) {bad}; known: "
                                         f"{', '.join(flowmotion.METHODS)}, {NOSWAP}")
    return ms


def _depth(text):
    try:
        synth.parse_depth(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc))
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flowmotion.experiments",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("name", choices=sorted(EXPERIMENTS), help="the experiment")
    ap.add_argument("--trials", type=int, help="trials per configuration "
                    "(default 1000; 200 for noise-sweep)")
    ap.add_argument("--noise", type=_floats, help="noise level(s) rho, comma-separated "
                    "(default 0.05,0.1 / 0.05 / 0.01,0.02,0.05,0.1,0.2,0.3)")
    ap.add_argument("--depth", type=_depth, default="uniform:2:4",
                    help="depth model (default uniform:2:4)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the scenes and noise")
    ap.add_argument("--sigma", choices=("known", "estimated"), default="known",
                    help="noise level given to the unbiased/dithered methods or estimated")
    ap.add_argument("--spacing", type=int, help="constraint spacing S (default 8; 4 for "
                    "earnshaw-table2-3)")
    ap.add_argument("--mask-size", type=int, default=7)
    ap.add_argument("--methods", type=_methods, help="comma-separated methods "
                    f"(library methods and {NOSWAP})")
    ap.add_argument("--fov", type=_floats, default=[10.0, 15.0, 30.0, 60.0],
                    help="noise-sweep: horizontal fields of view, degrees")
    ap.add_argument("--angles", type=_floats, default=[0.0, 26.565],
                    help="noise-sweep: angles of T from the optical axis, degrees")
    ap.add_argument("--omega", type=_floats, default=[-0.05, 0.0, -0.1],
                    help="noise-sweep: rotation, rad/frame (default the [EB] 4.1 value)")
    ap.add_argument("--size", type=_ints, default=None,
                    help="image sides, pixels, comma-separated (noise-sweep: default 64,30; "
                         "calibration: the first, default 64)")
    ap.add_argument("--progress", action="store_true",
                    help="noise-sweep: print the time after each configuration")
    ap.add_argument("--scenes", type=int, default=len(CALIBRATION_SCENES),
                    help=f"calibration: how many of its {len(CALIBRATION_SCENES)} scenes")
    ap.add_argument("--data", help="yosemite: the data folder (default: shared/data/yosemite "
                    "here or above, or $FLOWMOTION_YOSEMITE)")
    ap.add_argument("--csv", help="write the rows as CSV")
    ap.add_argument("--json", help="write settings and rows as JSON")
    ap.add_argument("--plot", help="write a figure, PNG or the format of the name (.jpg, "
                    ".pdf, .svg, ...; needs matplotlib)")
    args = ap.parse_args(argv)
    for key, val in DEFAULTS[args.name].items():
        if getattr(args, key) is None:
            setattr(args, key, val)
    if args.trials < 2:
        ap.error("--trials must be at least 2")
    if not 1 <= args.scenes <= len(CALIBRATION_SCENES):
        ap.error(f"--scenes must be between 1 and {len(CALIBRATION_SCENES)}")
    if len(args.omega) != 3:
        ap.error("--omega takes three comma-separated numbers")
    if any(r < 0 for r in (args.noise or [])):
        ap.error("--noise levels must be >= 0")
    if args.plot:  # a format matplotlib cannot write fails now, not after the run
        try:
            from .viz import figure_format

            figure_format(args.plot)
        except ImportError:
            pass  # the run goes on and says that the figure is skipped
        except ValueError as exc:
            ap.error(f"--plot: {exc}")
    EXPERIMENTS[args.name](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
