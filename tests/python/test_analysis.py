"""flowmotion.analysis: the library's mask and grid reproduced in Python, the
predicted statistics of [EB] section 3 against simulation, and the
constrained Cramer-Rao bound against a brute-force Fisher information."""
import math

import numpy as np
import pytest

import flowmotion
import reference as ref
from flowmotion import analysis, synth
from flowmotion.experiments import run_configuration


# -- the mask and the constraints are the library's ----------------------------
@pytest.mark.parametrize("k,separable", [(5, False), (7, False), (9, False), (7, True),
                                         (9, True)])
def test_mask_annihilates_quadratics(k, separable):
    c = analysis.subspace_mask(k, separable)
    r = k // 2
    d = (np.arange(k) - r) / r
    dy, dx = np.meshgrid(d, d, indexing="ij")
    # Rounding bounds, not the machine's digits: a sum of n = k^2 products
    # carries at most ~n eps sum |terms| (Higham's gamma_n), and the
    # projection's least-squares solve (numpy's LAPACK: its rounding varies
    # with the BLAS kernel of the CPU) leaves c orthogonal and symmetric to a
    # few eps of max |c| times cond(P) ~ 10; 2 n eps covers both.
    eps, n = np.finfo(float).eps, k * k
    for mono in (1 + 0 * dx, dx, dy, dx * dx, dx * dy, dy * dy):
        assert abs(np.sum(c * mono)) <= 2 * n * eps * np.sum(np.abs(c * mono))
    assert abs(np.sum(c * c) - 1.0) <= 2 * n * eps
    assert c[r, r] == c.max() > 0
    np.testing.assert_allclose(c, c.T, rtol=0, atol=2 * n * eps * np.abs(c).max())  # symmetric


def test_full_mask_is_the_closest_admissible_to_the_impulse():
    """c is r / |r| with r = e0 - P(P^T P)^-1 P^T e0 the residual of the
    impulse after projection onto the quadratics, for which r_00 = e0 . r =
    |r|^2; so r = c c_00 must satisfy r_00 = |r|^2."""
    c = analysis.subspace_mask(7)
    unnorm = c * c[3, 3]
    assert unnorm[3, 3] == pytest.approx(np.sum(unnorm * unnorm), rel=1e-12)


GEOMETRIES = [
    # (w, h, camera, mask_size, spacing, separable)
    (64, 64, flowmotion.Camera(160, 160, 31.5, 31.5), 7, 8, False),
    (70, 50, flowmotion.Camera(90, 110, 20.0, 30.0), 7, 4, False),  # off-centre grid
    (61, 47, flowmotion.Camera(80, 80, 30.0, 23.0), 9, 3, True),
    (53, 45, flowmotion.Camera(70, 75, 26.0, 22.0), 5, 5, False),
]


@pytest.mark.parametrize("w,h,cam,k,S,sep", GEOMETRIES)
def test_constraints_match_the_library(ctx, rng, w, h, cam, k, S, sep):
    """D from the Python constraints has the eigenvalues the library reports
    for subspace-biased (same mask, same centres, same units), also with
    invalid pixels; D - sigma^2 M matches subspace-unbiased (same M)."""
    sc = synth.scene(w, h, cam, T=ref.unit((0.3, -0.2, 1)), omega=(0.01, -0.02, 0.005),
                     depth="uniform:1:5", rho=0.05, rng=rng)
    flow = sc.flow.copy()
    flow[h // 2, w // 3] = np.nan  # removes the patches that hold it
    with ctx.plan(w, h, cam, mask_size=k, spacing=S, separable=sep, sigma_n=0.7) as plan:
        m = plan.estimate(flow, method="subspace-biased")
        mu = plan.estimate(flow, method="subspace-unbiased")
    cons = analysis.constraints(flow, cam, mask_size=k, spacing=S, separable=sep)
    rows, cols = analysis.constraint_centres(w, h, k, S)
    assert cons.tau.shape[0] == m.n_constraints < rows.size * cols.size
    vals = np.linalg.eigvalsh(cons.D)
    np.testing.assert_allclose(vals, m.eigenvalues, rtol=2e-6)  # float32 kernel sums
    st = analysis.ConstraintStatistics(sc.clean, cam, 0.7, mask_size=k, spacing=S,
                                       separable=sep, mask=np.isfinite(flow[..., 0]))
    np.testing.assert_allclose(np.linalg.eigvalsh(cons.D - 0.49 * st.M), mu.eigenvalues,
                               rtol=0, atol=2e-6 * vals[2])


@pytest.mark.parametrize("k,S,sep", [(7, 8, False), (7, 4, True), (5, 2, False)])
def test_tau_orthogonal_to_T_for_noise_free_flow(k, S, sep):
    cam = flowmotion.Camera(120, 130, 50.0, 35.0)
    sc = synth.scene(100, 80, cam, T=(0.6, -0.3, 0.7), omega=(0.02, -0.01, 0.03),
                     depth="loguniform:1:8", rng=3)
    tau = analysis.constraints(sc.clean, cam, mask_size=k, spacing=S, separable=sep).tau
    scale = np.linalg.norm(tau, axis=1)
    assert scale.min() > 0
    # tau = sum of k^2 terms c q: exactly orthogonal to T, up to the rounding
    # of that sum, (k^2 + 3) eps sum |c| max |q| (the dot product with T adds 3)
    x, y = ref.grid(100, 80, cam)
    u, v = sc.clean[..., 0] / cam.fx, sc.clean[..., 1] / cam.fy
    q_max = np.sqrt(u * u + v * v + (u * y - v * x) ** 2).max()
    c = analysis.subspace_mask(k, sep)
    bound = (k * k + 3) * np.finfo(float).eps * np.abs(c).sum() * q_max
    assert np.abs(tau @ sc.T).max() <= bound
    # and not orthogonal to another direction
    assert np.max(np.abs(tau @ ref.unit((0.5, -0.3, 0.8))) / scale) > 1e-3


# -- perturbation formulas -----------------------------------------------------
def test_second_order_eigenvector_mean_exact_for_a_two_point_perturbation():
    """With dD = +-eps B (each with probability 1/2), E[dD] = 0 and
    Cov(D_ab, D_cd) = eps^2 B_ab B_cd: the predicted mean (eq. 32 plus the
    unit normalisation) must equal the mean of the two exact eigenvectors to
    O(eps^4), and the covariance (eq. 31) their spread to O(eps^3)."""
    g = np.random.default_rng(0)
    Q, _ = np.linalg.qr(g.normal(size=(3, 3)))
    D = Q @ np.diag([0.1, 1.0, 2.5]) @ Q.T
    B = g.normal(size=(3, 3))
    B = B + B.T
    ref_dir = Q[:, 0]

    def errors(eps):
        S4 = eps ** 2 * np.einsum("ab,cd->abcd", B, B)
        vals, v1, cov, bias2, raw = analysis._eigen_moments(D, S4, ref_dir)
        exact = []
        for s in (1, -1):
            V = np.linalg.eigh(D + s * eps * B)[1]
            exact.append(V[:, 0] * np.sign(V[:, 0] @ ref_dir))
        exact = np.array(exact)
        d = exact[0] - exact.mean(0)
        return (np.linalg.norm(raw - exact.mean(0)), np.linalg.norm(raw - v1),
                np.abs(cov - np.outer(d, d)).max(), np.abs(cov).max())

    e1, shift1, c1, cs1 = errors(2e-3)
    e2, shift2, c2, cs2 = errors(1e-3)
    assert shift2 > 1e-7 and shift1 / shift2 == pytest.approx(4, rel=0.01)  # O(eps^2) shift
    assert e2 < 1e-3 * shift2 and e1 / e2 > 12  # the remainder is O(eps^4)
    assert c2 < 1e-2 * cs2 and c1 / c2 > 6  # the covariance is right to O(eps^3)


def test_renormalisation_sampling_matches_monte_carlo():
    """[EB] 3.5.2 by sampling the sphere equals a direct Monte Carlo of the
    same Gaussian model (tangent-plane Gaussian, mapped back, renormalised)."""
    g = np.random.default_rng(1)
    m = ref.unit((0.3, 0.1, 1.0))
    P = analysis.tangent_basis(m)
    Ct = np.array([[4e-3, 1e-3], [1e-3, 1e-3]])
    cov_w = P @ Ct @ P.T
    A = g.normal(size=(3, 3))
    Mi = A @ A.T + np.eye(3)
    raw, mean, cov = analysis.renormalised_moments(Mi, m, cov_w, n=40000)
    w = g.multivariate_normal(np.zeros(2), Ct, size=400000)
    ok = np.sum(w * w, 1) < 1
    u = np.sqrt(1 - np.sum(w[ok] ** 2, 1))[:, None] * m + w[ok] @ P.T
    t = u @ Mi.T
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    np.testing.assert_allclose(raw, t.mean(0), atol=3e-4)
    np.testing.assert_allclose(cov, np.cov(t.T), rtol=0.02, atol=1e-6)
    # and the renormalisation does move the mean away from Mi m / |Mi m|
    direct = Mi @ m / np.linalg.norm(Mi @ m)
    assert np.linalg.norm(mean - direct) > 1e-4


# -- predictions against simulation on the [EB] Table 2/3 setup ------------------
TRIALS = 400


@pytest.fixture(scope="module")
def table23(ctx):
    """[EB] Tables 2-3 setup (64 x 64, f = 160 px, 7 x 7, S = 4, 5% noise;
    depth uniform in [2, 4]) simulated for the four predicted methods."""
    sc = synth.earnshaw_scene(rho=0.05, rng=1)
    methods = ["subspace-biased", "subspace-dithered", "subspace-unbiased",
               "subspace-whitened"]
    sim = run_configuration(ctx, sc, methods, TRIALS, np.random.default_rng(2), spacing=4)
    st = analysis.ConstraintStatistics(sc.clean, sc.camera, sc.sigma[0], spacing=4, T=sc.T)
    return sc, sim, {m: st.predict(m) for m in methods}


@pytest.mark.parametrize("method", ["subspace-biased", "subspace-dithered", "subspace-unbiased",
                                    "subspace-whitened"])
def test_predicted_statistics_agree_with_simulation(table23, method):
    """Tolerances: the mean within 4 Monte Carlo standard errors plus 1e-3
    (the truncation of the second-order expansion); the trace of the
    covariance within 25% (3 standard errors of a variance at 400 trials plus
    ~10% that first-order theory may miss; [EB]'s own predicted/simulated
    gaps in Table 3 are 12-28%), its principal axis within 5 degrees."""
    sc, sim, pred = table23
    s, p = sim[method], pred[method]
    assert s["failed"] == 0
    S = np.asarray(s["cov"])
    se = np.sqrt(np.diag(S) / TRIALS)
    np.testing.assert_array_less(np.abs(np.asarray(s["mean"]) - p.mean), 4 * se + 1e-3)
    assert np.trace(S) == pytest.approx(np.trace(p.cov), rel=0.25)
    a = np.linalg.eigh(S)[1][:, -1]
    b = np.linalg.eigh(p.cov)[1][:, -1]
    assert math.degrees(math.acos(min(1.0, abs(a @ b)))) < 5
    if method == "subspace-unbiased":
        # an unbiased D does not give an unbiased T ([EB] 3.5): the predicted
        # second-order bias (3 standard errors here) is there and the
        # simulation shows it on the same side
        dp, ds = p.mean[0] - sc.T[0], s["mean"][0] - sc.T[0]
        assert abs(dp) > 1e-3 and dp * ds > 0
    if method == "subspace-biased":
        assert s["error"] > 0.1 and np.linalg.norm(p.mean - sc.T) > 0.1


def test_prediction_bad_input():
    sc = synth.earnshaw_scene(rng=1)
    with pytest.raises(ValueError, match="no prediction"):
        analysis.predict(sc.clean, sc.camera, 1.0, "optimized")
    with pytest.raises(ValueError, match="positive"):
        analysis.predict(sc.clean, sc.camera, 0.0)
    with pytest.raises(ValueError, match="odd"):
        analysis.subspace_mask(6)
    with pytest.raises(ValueError, match="shape"):
        analysis.constraints(sc.clean[..., 0], sc.camera)
    with pytest.raises(TypeError, match="Camera"):
        analysis.constraints(sc.clean, (160, 160, 31.5, 31.5))


# -- the constrained Cramer-Rao bound --------------------------------------------
def test_crlb_matches_brute_force_fisher_information():
    """Fisher information of all parameters (T, Omega, every inverse depth)
    by central differences of the reference motion field, then Gorman &
    Hero's U (U^T J U)^-1 U^T with U the null space of the gradient of
    |T|^2 - 1; against the Schur-complement bound of analysis.crlb."""
    w, h = 12, 10
    cam = flowmotion.Camera(20.0, 24.0, 5.0, 4.0)
    g = np.random.default_rng(3)
    T = ref.unit((0.4, -0.2, 1.0))
    omega = np.array([0.01, -0.02, 0.015])
    depth = g.uniform(1.0, 4.0, (h, w))
    depth[0, 0] = np.inf  # a point at infinity
    mask = np.ones((h, w), bool)
    mask[5, 3:6] = False
    sigma = 0.3
    use = mask.ravel()
    n = int(use.sum())

    def flow_of(theta):
        Tt, wt, rho = theta[:3], theta[3:6], np.zeros(h * w)
        rho[use] = theta[6:]
        Z = np.where(rho.reshape(h, w) == 0, np.inf, 1.0 / np.where(rho == 0, 1, rho)
                     .reshape(h, w))
        return ref.motion_field(w, h, cam, Tt, wt, Z)[mask].ravel()

    theta0 = np.concatenate([T, omega, 1.0 / depth.ravel()[use]])
    step = 1e-6
    Jac = np.empty((2 * n, theta0.size))
    for i in range(theta0.size):
        e = np.zeros_like(theta0)
        e[i] = step
        Jac[:, i] = (flow_of(theta0 + e) - flow_of(theta0 - e)) / (2 * step)
    F = Jac.T @ Jac / sigma ** 2
    grad = np.zeros(theta0.size)
    grad[:3] = 2 * T
    U = np.linalg.svd(grad[None, :])[2][1:].T  # orthonormal null space of the gradient
    full = U @ np.linalg.inv(U.T @ F @ U) @ U.T
    b = analysis.crlb(cam, w, h, T, omega, depth, sigma, mask=mask)
    assert b.n_pixels == n
    np.testing.assert_allclose(b.T, full[:3, :3], rtol=1e-6, atol=1e-9 * np.abs(full).max())
    np.testing.assert_allclose(b.omega, full[3:6, 3:6], rtol=1e-6)
    np.testing.assert_allclose(b.T @ T, 0, atol=1e-12)  # on the tangent plane
    # the bound scales with sigma^2 and with the length convention of T
    b2 = analysis.crlb(cam, w, h, 3 * T, omega, 3 * depth, 2 * sigma, mask=mask)
    np.testing.assert_allclose(b2.T, 4 * b.T, rtol=1e-10)


def test_crlb_vectorised_on_a_large_field_and_bad_input():
    sc = synth.scene(640, 480, fov=60, T=(0.3, 0.1, 1), omega=(0.001, 0.002, 0), rng=0)
    b = analysis.crlb(sc.camera, 640, 480, sc.T, sc.omega, sc.depth, 0.5)
    assert b.n_pixels == 640 * 480 and 0 < b.rms_angle_deg < 0.1
    assert np.all(np.linalg.eigvalsh(b.omega) > 0)
    with pytest.raises(ValueError, match="positive"):
        analysis.crlb(sc.camera, 640, 480, sc.T, sc.omega, sc.depth, 0.0)
    with pytest.raises(ValueError, match="shape"):
        analysis.crlb(sc.camera, 640, 480, sc.T, sc.omega, sc.depth[:10], 1.0)
    with pytest.raises(ValueError, match="non-zero"):
        analysis.crlb(sc.camera, 640, 480, (0, 0, 0), sc.omega, sc.depth, 1.0)
    with pytest.raises(flowmotion.DegenerateError):
        analysis.crlb(sc.camera, 640, 480, sc.T, sc.omega, np.full((480, 640), np.inf), 1.0)


CRLB_TRIALS = 150


def test_crlb_below_every_estimator_and_approached(ctx):
    """On the Table 2/3 setup the sample covariance of every (nearly)
    unbiased estimator is above the bound on the tangent plane, within Monte
    Carlo error (an eigenvalue ratio below 1 by more than 3 standard errors,
    3 sqrt(2/n), fails); bh-ml2 attains it and subspace-optimized comes
    within a small factor, while the one-pass subspace methods are 10-100
    times above it. bh-general, strongly biased towards the optical axis,
    has a covariance *below* the bound: the bound is for unbiased estimators."""
    sc = synth.earnshaw_scene(rho=0.05, rng=1)
    methods = ["subspace-biased", "subspace-dithered", "subspace-unbiased", "subspace-whitened",
               "subspace-optimized", "bh-ml2", "bh-general"]
    sim = run_configuration(ctx, sc, methods, CRLB_TRIALS, np.random.default_rng(5), spacing=4)
    b = analysis.crlb(sc.camera, 64, 64, sc.T, sc.omega, sc.depth, sc.sigma[0])
    P = b.basis
    Li = np.linalg.inv(np.linalg.cholesky(P.T @ b.T @ P))
    floor = 1 - 3 * math.sqrt(2 / CRLB_TRIALS)
    ratios = {}
    for m in methods:
        S = P.T @ np.asarray(sim[m]["cov"]) @ P
        ratios[m] = np.linalg.eigvalsh(Li @ S @ Li.T)
    for m in methods[:-1]:
        assert ratios[m][0] > floor, (m, ratios[m])
    assert ratios["bh-ml2"][1] < 1.5
    opt = np.trace(np.asarray(sim["subspace-optimized"]["cov"])) / np.trace(b.T)
    assert opt < 4
    for m in ("subspace-dithered", "subspace-unbiased", "subspace-whitened"):
        assert np.trace(np.asarray(sim[m]["cov"])) / np.trace(b.T) > 10 * opt / 4
    assert sim["bh-general"]["error"] > 0.1 and ratios["bh-general"][1] < 1


# -- the harness runs from one command each --------------------------------------
@pytest.mark.parametrize("argv", [
    ["earnshaw-table1", "--trials", "3"],
    ["earnshaw-table2-3", "--trials", "3"],
    ["noise-sweep", "--trials", "2", "--noise", "0,0.05", "--fov", "30", "--angles", "26.565",
     "--methods", "subspace-whitened,bh-translation,optimized-noswap"],
    ["calibration", "--trials", "3", "--scenes", "2", "--methods",
     "bh-ml2,subspace-whitened"],
    ["model-choice", "--trials", "3", "--fov", "30", "--noise", "0.05"],
])
def test_experiments_end_to_end(tmp_path, capsys, argv):
    import csv
    import json
    from flowmotion import experiments
    out = tmp_path / "out"
    assert experiments.main(argv + ["--json", f"{out}.json", "--csv", f"{out}.csv",
                                    "--plot", f"{out}.png"]) == 0
    text = capsys.readouterr().out
    assert "uniform in [2, 4]" in text  # the depth distribution is stated
    data = json.loads((tmp_path / "out.json").read_text())
    with (tmp_path / "out.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(data["rows"]) > 0
    if argv[0] == "earnshaw-table1":
        assert "0.1627" in text and "Optimized (Swapping)" in text  # the paper beside ours
        r = next(r for r in data["rows"] if r["method"] == "subspace-optimized")
        assert r["paper_swaps"] == 2 and len(r["mean"]) == 3 and r["trials"] == 3
    if argv[0] == "earnshaw-table2-3":
        assert "constrained CRLB" in text and "0.0290" in text
        assert any("pred_cov" in r for r in data["rows"])
    if argv[0] == "calibration":
        assert {r["method"] for r in data["rows"]} == {"bh-ml2", "subspace-whitened"}
        assert all(0 <= r["coverage95"] <= 1 for r in data["rows"])
        assert "bias_deg" in next(r for r in data["rows"] if r["method"] == "subspace-whitened")
    if argv[0] == "model-choice":
        # an easy regime: every true model is answered, T within a degree
        assert {r["true_model"] for r in data["rows"]} == {"none", "rotation", "translation",
                                                           "general"}
        assert all(r["correct"] == 1 for r in data["rows"])
        assert all(r["T_rms_deg"] < 1 for r in data["rows"] if r["T_rms_deg"] is not None)
    plot_written = (tmp_path / "out.png").exists()
    assert plot_written or "matplotlib is not installed" in text


def test_experiments_bad_arguments(capsys):
    from flowmotion import experiments
    for argv in (["nope"], ["earnshaw-table1", "--depth", "cubic:1"],
                 ["earnshaw-table1", "--methods", "bh-magic"], ["noise-sweep", "--omega", "1,2"],
                 ["earnshaw-table1", "--trials", "1"], ["calibration", "--scenes", "0"]):
        with pytest.raises(SystemExit) as exc:
            experiments.main(argv)
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown depth model" in err and "bh-magic" in err and "three" in err
    assert "--scenes must be between 1 and 8" in err


def test_run_trials_batches_and_survives_failures(ctx):
    from flowmotion.experiments import NOSWAP, _Grid, run_trials
    sc = synth.earnshaw_scene(rho=0.05, rng=1)
    fields = sc.trials(4, 0)
    fields[1] = 0.0  # zero flow: every translation method fails on it
    methods = ["subspace-whitened", "subspace-optimized", NOSWAP]
    with ctx.plan(64, 64, sc.camera) as plan:
        res = run_trials(plan, fields, methods, _Grid(sc.camera, 64, 64))
        for m in methods:
            np.testing.assert_array_equal(res[m]["failed"], [False, True, False, False])
        for i in (0, 2, 3):
            e = plan.estimate(fields[i], method="subspace-optimized")
            np.testing.assert_array_equal(res["subspace-optimized"]["T"][i], e.T)
            # without swapping (none occurs here) the same search from v1, on
            # the full-field objective: at least as good a fit as the
            # library's coarse-to-fine search (row-subsampled objective), and
            # close to it
            assert not e.swapped
            t = res[NOSWAP]["T"][i]
            assert ref.angle(t, e.T) < 0.05
            full = plan.rotation_given(fields[i], t).residual
            assert full <= plan.rotation_given(fields[i], e.T).residual * (1 + 1e-9)
