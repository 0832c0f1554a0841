"""The benchmark's own pieces (bench/): the numpy implementations it times
give the library's answer, its finite-motion scenes are exact two-view
motions in the README's OpenCV convention, and its size fit is right.
No timing is asserted."""
import pathlib
import sys

import numpy as np
import pytest

import flowmotion

BENCH = pathlib.Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))

import numpy_impl  # noqa: E402
import run as bench_run  # noqa: E402

W, H = 96, 72
CAM = flowmotion.Camera(90.0, 95.0, 45.5, 34.0)


@pytest.fixture(scope="module")
def flow():
    return bench_run.scene(W, H, CAM, np.random.default_rng(2))


def angle(a, b):
    return np.arccos(min(1.0, abs(float(a @ b)) / np.linalg.norm(a) / np.linalg.norm(b)))


@pytest.mark.parametrize("k", [5, 7])
@pytest.mark.parametrize("separable", [False, True])
def test_mask_annihilates_quadratics(k, separable):
    c = numpy_impl.mask_coefficients(k, separable)
    assert c.shape == (k, k)
    assert np.sum(c * c) == pytest.approx(1.0)
    d = np.arange(k) - k // 2
    dy, dx = np.meshgrid(d, d, indexing="ij")
    # a sum of k^2 products: at most ~2 k^2 eps sum |terms| of rounding
    # (Higham's gamma_n, and the projection's solve), whatever the CPU's BLAS
    for p in (np.ones_like(dx), dx, dy, dx * dx, dx * dy, dy * dy):
        assert abs(np.sum(c * p)) <= 2 * k * k * np.finfo(float).eps * np.sum(np.abs(c * p))
    assert c[k // 2, k // 2] == c.max()


def test_mask_size_checked():
    with pytest.raises(ValueError, match="odd"):
        numpy_impl.mask_coefficients(6)


@pytest.mark.parametrize("method,opts", [
    ("bh-translation", {}), ("bh-rotation", {}), ("subspace-biased", {"spacing": 4}),
    ("subspace-biased", {"spacing": 8, "mask_size": 5}), ("subspace-biased", {"spacing": 1}),
    ("subspace-biased", {"spacing": 1, "separable": True})])
def test_numpy_matches_library(ctx, flow, method, opts):
    npl = numpy_impl.NumpyPlan(W, H, CAM, **opts)
    fn = {"bh-translation": npl.bh_translation, "bh-rotation": npl.bh_rotation,
          "subspace-biased": npl.subspace_biased}[method]
    T, omega = fn(flow)
    with ctx.plan(W, H, CAM, **opts) as plan:
        m = plan.estimate(flow, method)
    if method != "bh-rotation":
        assert T @ m.T > 0
        assert angle(T, m.T) <= bench_run.TOL_T_RAD / 10
    np.testing.assert_allclose(omega, m.omega, rtol=0, atol=bench_run.TOL_OMEGA / 10)


def test_numpy_rejects_wrong_shape():
    with pytest.raises(ValueError, match="flow must have shape"):
        numpy_impl.NumpyPlan(W, H, CAM).bh_translation(np.zeros((H, W + 1, 2), np.float32))


def test_finite_scene_is_a_rigid_two_view_motion():
    """X2 = R X1 + t with R = Rodrigues(-Omega), t = -T: the epipolar
    constraint x2^T [t]x R x1 = 0 holds, and the field is close to the
    instantaneous one for this small motion."""
    rng = np.random.default_rng(3)
    fin = bench_run.scene(W, H, CAM, rng, finite=True, noise=0.0).astype(np.float64)
    inst = bench_run.scene(W, H, CAM, np.random.default_rng(3), noise=0.0).astype(np.float64)
    cols, rows = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    x1 = np.stack([(cols - CAM.cx) / CAM.fx, (rows - CAM.cy) / CAM.fy, np.ones_like(cols)])
    x2 = np.stack([(cols + fin[..., 0] - CAM.cx) / CAM.fx, (rows + fin[..., 1] - CAM.cy) / CAM.fy,
                   np.ones_like(cols)])
    t = -bench_run.SPEED * bench_run.T_TRUE
    R = bench_run.rodrigues(-bench_run.OMEGA_TRUE)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E = tx @ R
    resid = np.einsum("ihw,ij,jhw->hw", x2, E, x1)
    assert np.abs(resid).max() < 1e-7 * np.abs(fin).max() / CAM.fx + 1e-9
    # first order in the motion: the two fields agree to a few per cent
    assert np.abs(fin - inst).max() < 0.05 * np.abs(inst).max()
    assert np.abs(fin - inst).max() > 0   # ... but are not the same scene


def test_opencv_pose_recovers_the_finite_motion():
    cv2 = pytest.importorskip("cv2")
    cv2.setRNGSeed(0)
    w, h = 160, 120
    cam = flowmotion.Camera.from_fov(w, h, 60)
    fin = bench_run.scene(w, h, cam, np.random.default_rng(4), finite=True, noise=0.0)
    K = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    cols, rows = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    p1 = np.stack([cols.ravel(), rows.ravel()], 1)
    idx = np.random.default_rng(5).choice(w * h, 2000, replace=False)
    T, omega = bench_run.opencv_pose(cv2, p1[idx], (p1 + fin.reshape(-1, 2))[idx], K)
    assert np.degrees(angle(T, bench_run.T_TRUE)) < 0.5 and T @ bench_run.T_TRUE > 0
    np.testing.assert_allclose(omega, bench_run.OMEGA_TRUE, atol=2e-4)


def test_fit_scaling_recovers_a_line():
    sizes = []
    for p in (1e5, 4e5, 9e5, 2e6):
        t = 0.5 + 3e-6 * p
        sizes.append({"pixels": int(p), "numpy": [],
                      "rows": [{"method": "m", "S": "8", "single": {"median_ms": t},
                                "batched": {"median_ms": t}}]})
    fit = [f for f in bench_run.fit_scaling(sizes) if f["mode"] == "single"][0]
    assert fit["ns_per_pixel"] == pytest.approx(3.0)
    assert fit["intercept_ms"] == pytest.approx(0.5)
    assert fit["r2"] == pytest.approx(1.0)


def test_issue12_goals_are_ratios_of_the_runs_rows():
    """goals_issue12 reads its ratios from rows of one run: robust over plain
    (single calls only: the robust rows have no batched figure, which the
    size fit must skip), bh-ml2 over bh-general, against the read kernel."""
    def row(m, S, ms, batched=True):
        r = {"method": m, "S": S, "single": {"median_ms": ms}}
        if batched:
            r["batched"] = {"median_ms": ms}
            r["batch_n"] = 10
        return r

    vga = {"size": "640x480", "pixels": 640 * 480, "numpy": [], "rows": [
        row("bh-general", "8", 2.0), row("bh-general", "8 fast", 1.0),
        row("bh-ml2", "8", 5.0), row("bh-ml2", "8 fast", 4.0),
        row("bh-general", "8 robust tukey", 9.0, batched=False),
        row("bh-general", "8 robust cauchy", 12.0, batched=False),
        row("subspace-biased", "8", 10.0), row("auto", "8", 60.0)]}
    big = {"size": "1920x1080", "pixels": 1920 * 1080, "numpy": [], "rows": [
        row("subspace-biased", "8 fast", 1.0), row("subspace-biased", "8", 8.0),
        row("subspace-biased", "1 sep", 3.0)]}
    result = {"sizes": [vga, big],
              "bandwidth": [{"size": "1920x1080", "bound_ms": 0.5}]}
    g = {x["goal"]: x for x in bench_run.goals_issue12(result)}
    r = g["robust tukey bh-general vs plain, 640x480"]
    assert r["measured"] == pytest.approx(4.5) and r["met"]
    r = g["robust cauchy bh-general vs plain, 640x480"]
    assert r["measured"] == pytest.approx(6.0) and not r["met"]
    assert g["bh-ml2 vs bh-general, 640x480 (default plan)"]["measured"] == pytest.approx(2.5)
    assert g["bh-ml2 vs bh-general, 640x480 (covariance off)"]["measured"] == pytest.approx(4.0)
    assert g["auto vs subspace-biased, 640x480"]["measured"] == pytest.approx(6.0)
    k = g["subspace-biased S=8 1080p vs the read kernel (covariance, pixel check off)"]
    assert k["measured"] == pytest.approx(2.0) and k["met"]
    s1 = g["dense subspace-biased S=1 1080p vs the read kernel (separable mask)"]
    assert s1["measured"] == pytest.approx(6.0) and s1["met"]
    # the size fit takes the robust rows' single times and skips their
    # batched figures, which they do not have (three sizes: a fit exists)
    sizes = [{"size": f"{n}x{n}", "pixels": n * n, "numpy": [],
              "rows": [row("bh-general", "8 robust tukey", 1.0 + 1e-5 * n * n, batched=False)]}
             for n in (100, 200, 400)]
    fits = [f for f in bench_run.fit_scaling(sizes) if f["S"] == "8 robust tukey"]
    assert [f["mode"] for f in fits] == ["single"]
    assert fits[0]["ns_per_pixel"] == pytest.approx(10.0)  # 1e-5 ms a pixel
