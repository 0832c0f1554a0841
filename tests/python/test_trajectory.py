"""flowmotion.sequence: trajectories from sequences (issue 13 item 4).

Truth comes from flowmotion.synth.path_sequence (a camera flying over one
terrain along a known SE(3) path, each frame's depth ray-cast from its own
pose) and, for the rigid-motion algebra, from independent references:
numerical integration of the pose ODE, scipy's rotations, evo's reader.
"""
import copy
import json
import math
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

import flowmotion
from flowmotion import io as fio
from flowmotion import sequence as sq
from flowmotion import synth
from conftest import YOSEMITE

# a camera curving to the right (1.1 deg/frame of yaw) while flying forward
# and slightly down, speed changing by up to 25 % from pair to pair
N = 6
SPEEDS = 0.05 * np.array([1.0, 1.2, 1.0, 1.1, 1.0, 0.8])
_r = np.random.default_rng(3)
DIRS = np.array([[0.1, -0.05, 1.0]] * N) + _r.normal(0, 0.03, (N, 3))
VEL = DIRS / np.linalg.norm(DIRS, axis=1)[:, None] * SPEEDS[:, None]
OMEGA = np.array([[0.002, 0.02, 0.003]] * N) + _r.normal(0, 0.002, (N, 3))


@pytest.fixture(scope="module")
def path_inst():
    return synth.path_sequence(80, 60, fov=60, velocities=VEL, omegas=OMEGA, rho=0.01, rng=1,
                               flow="instantaneous")


@pytest.fixture(scope="module")
def path_disp():
    return synth.path_sequence(80, 60, fov=60, velocities=VEL, omegas=OMEGA, rho=0.01, rng=1)


def _angle_deg(Ra, Rb):
    return math.degrees(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def _rand_rotvec(rng, max_angle=math.pi):
    axis = rng.normal(size=3)
    return axis / np.linalg.norm(axis) * rng.uniform(0, max_angle)


# ---------------------------------------------------------------------------
# rigid-motion algebra
# ---------------------------------------------------------------------------
def test_so3_exp_matches_scipy_and_the_series(rng):
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    for _ in range(50):
        w = _rand_rotvec(rng)
        assert np.abs(sq.so3_exp(w) - Rotation.from_rotvec(w).as_matrix()).max() < 1e-14
    # across the switch to the series (|w| = 1e-4): no jump beyond rounding
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for t in (0.99e-4, 1.01e-4, 1e-9, 0.0):
        ref = Rotation.from_rotvec(t * axis).as_matrix()
        assert np.abs(sq.so3_exp(t * axis) - ref).max() < 1e-15


def test_se3_exp_integrates_the_constant_twist(rng):
    """exp of (v, w) = the pose after one unit of time of a body moving with
    body-frame velocity v and angular velocity w (dR/dt = R [w]x, dp/dt =
    R v), integrated numerically (RK4, 2000 steps: error ~1e-13)."""
    def rhs(state, v, w):
        R = state[:9].reshape(3, 3)
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate([(R @ K).ravel(), R @ v])

    for scale in (1.0, 1e-3, 1e-6):
        v = rng.normal(size=3)
        w = _rand_rotvec(rng, 2.0) * scale
        state = np.concatenate([np.eye(3).ravel(), np.zeros(3)])
        n = 2000
        h = 1.0 / n
        for _ in range(n):
            k1 = rhs(state, v, w)
            k2 = rhs(state + 0.5 * h * k1, v, w)
            k3 = rhs(state + 0.5 * h * k2, v, w)
            k4 = rhs(state + h * k3, v, w)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        R, p = sq.se3_exp(v, w)
        assert np.abs(R - state[:9].reshape(3, 3)).max() < 1e-11
        assert np.abs(p - state[9:]).max() < 1e-11


def test_quaternions_hamilton_w_last(rng):
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    cases = [_rand_rotvec(rng) for _ in range(40)]
    cases += [np.array([math.pi, 0, 0]), np.array([0, math.pi - 1e-9, 0]),
              np.array([0, 0, 1e-12]), np.zeros(3)]
    for w in cases:
        R = sq.so3_exp(w)
        q = sq.quaternion_from_matrix(R)
        ref = Rotation.from_matrix(R).as_quat()  # scipy: (x, y, z, w), Hamilton
        assert q[3] >= 0
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-12
        assert np.abs(sq.matrix_from_quaternion(q) - R).max() < 1e-12
    # a rotation about z by +90 deg: q = (0, 0, sin 45, cos 45)
    q = sq.quaternion_from_matrix(sq.so3_exp([0, 0, math.pi / 2]))
    assert np.allclose(q, [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    with pytest.raises(ValueError, match="not a rotation"):
        sq.quaternion_from_matrix(np.diag([1.0, 1.0, -1.0]))


def test_pose_increment_matches_opencv_convention_and_the_flow():
    """The README's convention: the points move by X2 = R X1 + t with R =
    Rodrigues(-Omega) (Motion.to_opencv); the camera-to-world increment is
    then exp([Omega]x) = R^T. Checked on a scene point: the increment's
    relative motion, projected, reproduces the model flow (1/Z) A T + B
    Omega to first order (the difference shrinks as h^2)."""
    T = np.array([0.3, -0.2, 0.93])
    T /= np.linalg.norm(T)
    om = np.array([0.01, -0.02, 0.015])
    m = flowmotion.Motion(T=T, omega=om, eigenvalues=np.zeros(3),
                          eigenvectors=np.eye(3), condition=1.0, residual=0.0, n_valid=1,
                          method="x")
    R_cv, t_cv = m.to_opencv()
    R, p = sq.se3_exp(T, om)
    assert np.abs(R.T - R_cv).max() < 1e-15
    assert np.abs(t_cv + T).max() < 1e-15
    cam = flowmotion.Camera(100.0, 100.0, 1.0, 1.0)
    xm, ym, Z = 0.01, 0.01, 5.0  # pixel (2, 2) of the 3 x 3 image
    errs = []
    for h in (1e-2, 1e-3):
        Rh, ph = sq.se3_exp(h * T, h * om)
        X1 = Rh.T @ (Z * np.array([xm, ym, 1.0]) - ph)
        disp = (X1[:2] / X1[2] - [xm, ym]) * 100.0
        model = synth.motion_field(cam, 3, 3, h * T, h * om, np.full((3, 3), Z))[2, 2]
        errs.append(np.abs(disp - model).max() / np.abs(model).max())
    assert errs[1] < 0.2 * errs[0] and errs[1] < 2e-3


# ---------------------------------------------------------------------------
# depth maps and the scale ratio
# ---------------------------------------------------------------------------
def test_pair_fields_inverse_depth_is_the_library_depth(ctx, path_inst):
    seq = path_inst
    flow = seq.clean[0].astype(np.float32)
    with ctx.plan(80, 60, seq.camera) as plan:
        m = plan.estimate(flow, method="bh-ml2")
        z = plan.depth(flow, m)
    f = sq.pair_fields(flow, m, seq.camera)
    ok = np.isfinite(z) & (z > 0) & f.inlier
    assert ok.sum() > 0.95 * z.size and f.usable.sum() > 0.2 * z.size
    # float32 depth pass against the float64 eq. 15: rounding of the flow
    assert np.abs(f.rho[ok] * z[ok] - 1).max() < 1e-4
    # and the truth (units of |v_0|), noise-free
    truth = seq.depths[0] / seq.speeds[0]
    assert np.abs(f.rho[ok] * truth[ok] - 1).max() < 1e-4


def test_scale_ratio_needs_the_axial_and_rotation_corrections(ctx):
    """Straight forward flight over the terrain at depth ~20 |T|: without the
    correction Z_k+1 = Z_k - T_z the ratio would be off by ~1/20 = 5%."""
    vel = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.065]])
    om = np.zeros((2, 3))
    seq = synth.path_sequence(80, 60, fov=60, velocities=vel, omegas=om, rng=2,
                              flow="instantaneous")
    with ctx.plan(80, 60, seq.camera) as plan:
        ms = [plan.estimate(f, method="bh-ml2") for f in seq.flows]
    fields = [sq.pair_fields(f, m, seq.camera) for f, m in zip(seq.flows, ms)]
    r = sq.scale_ratio(seq.flows[0], ms[0], fields[0], fields[1], seq.camera)
    assert r.known and r.n_pixels > 500
    assert abs(r.ratio / 1.3 - 1) < 2e-3
    # the uncorrected ratio, d_k / d_k+1 at the same points, is several % off
    import dataclasses
    naive = dataclasses.replace(ms[0], T=np.zeros(3), cov=None)  # tau = 0: no axial change
    r0 = sq.scale_ratio(seq.flows[0], naive, fields[0], fields[1], seq.camera)
    assert abs(r0.ratio / 1.3 - 1) > 0.02


def test_scale_ratio_unknown_when_nothing_qualifies(path_inst):
    seq = path_inst
    m = flowmotion.Motion(T=seq.T[0], omega=seq.omega[0], eigenvalues=np.zeros(3),
                          eigenvectors=np.eye(3), condition=1.0, residual=0.0, n_valid=1,
                          method="x")
    f0 = sq.pair_fields(seq.flows[0], m, seq.camera, min_parallax_px=1e9)
    f1 = sq.pair_fields(seq.flows[1], m, seq.camera)
    r = sq.scale_ratio(seq.flows[0], m, f0, f1, seq.camera)
    assert not r.known and math.isinf(r.log_sigma) and "qualify" in r.reason


# ---------------------------------------------------------------------------
# whole trajectories against known poses, through evo
# ---------------------------------------------------------------------------
def _evo_ape(seq, path):
    """Translation APE (rmse, max) after a Sim(3) alignment, the estimate
    read back from the TUM file by evo; and evo's trajectory."""
    file_interface = pytest.importorskip("evo.tools.file_interface")
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    est = file_interface.read_tum_trajectory_file(str(path))
    q = np.array([sq.quaternion_from_matrix(R) for R in seq.rotations])
    ref = PoseTrajectory3D(positions_xyz=seq.positions,
                           orientations_quat_wxyz=np.roll(q, 1, axis=1),
                           timestamps=est.timestamps.copy())
    aligned = copy.deepcopy(est)
    aligned.align(ref, correct_scale=True)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    stats = ape.get_all_statistics()
    return stats["rmse"], stats["max"], est


def _check_against_truth(seq, tr, tmp_path):
    out = tmp_path / "poses.txt"
    tr.write(out)
    rmse, worst, est = _evo_ape(seq, out)
    # evo reads back exactly what we hold: positions and (w first) quaternions
    assert np.abs(est.positions_xyz - tr.positions).max() < 1e-12
    assert np.abs(np.roll(est.orientations_quat_wxyz, -1, axis=1) - tr.quaternions).max() < 1e-12
    path_length = np.linalg.norm(np.diff(seq.positions, axis=0), axis=1).sum()
    rot = max(_angle_deg(a, b) for a, b in zip(tr.rotations, seq.rotations))
    ratio_err = np.abs(tr.ratios[1:] / (SPEEDS[1:] / SPEEDS[:-1]) - 1)
    t_err = max(math.degrees(math.acos(min(1.0, float(s.motion.T @ t))))
                for s, t in zip(tr.steps, seq.T))
    return rmse / path_length, worst / path_length, rot, ratio_err, t_err


def test_trajectory_of_instantaneous_flows(path_inst, tmp_path):
    """Flows that are exactly the model's (u = A v / Z + B Omega at frame
    k) with 1 % noise: the estimates fit them exactly up to noise, so what
    is left is the warp x + u (first order in the motion per frame) and the
    noise. Measured (80 x 60): APE rmse 0.04 % of the path, ratios within
    0.25 %, orientation 0.004 deg after 6 pairs."""
    tr = sq.trajectory(path_inst.flows, path_inst.camera, kind="flows", fps=30)
    assert [s.status for s in tr.steps] == ["reference"] + ["measured"] * (N - 1)
    assert np.allclose(tr.times, np.arange(N + 1) / 30) and tr.time_unit == "s"
    rel, worst, rot, ratio_err, t_err = _check_against_truth(path_inst, tr, tmp_path)
    assert rel < 1e-3 and worst < 2e-3
    assert ratio_err.max() < 5e-3
    assert rot < 0.02 and t_err < 0.2


def test_trajectory_of_displacement_flows(path_disp, tmp_path):
    """Flows that are the exact correspondences (what a flow method
    measures): the instantaneous model of the estimators is then first-order
    (1.1 deg of rotation and 1/30 of the depth per frame here), which biases
    T by 0.7 deg and the ratios by up to 1.1 % (measured, noise-free too):
    the trajectory is still within 0.1 % of the path length after Sim(3)."""
    tr = sq.trajectory(path_disp.flows, path_disp.camera, kind="flows")
    assert tr.time_unit == "frame" and np.array_equal(tr.times, np.arange(N + 1))
    rel, worst, rot, ratio_err, t_err = _check_against_truth(path_disp, tr, tmp_path)
    assert rel < 3e-3 and worst < 5e-3
    assert ratio_err.max() < 0.02
    assert rot < 0.2 and t_err < 1.0


def test_rotation_only_pair_holds_the_scale(path_inst):
    seq = path_inst
    h, w = seq.flows.shape[1:3]
    rot = synth.motion_field(seq.camera, w, h, (0, 0, 0), (0.002, 0.02, 0.003),
                             np.ones((h, w)))
    noisy = rot + np.random.default_rng(0).normal(0, 0.02, rot.shape)
    flows = [seq.flows[0], seq.flows[1], noisy.astype(np.float32), seq.flows[3]]
    with pytest.warns(sq.TrajectoryWarning, match="pair 3 .*unknown"):
        tr = sq.trajectory(flows, seq.camera)
    status = [s.status for s in tr.steps]
    assert status == ["reference", "measured", "no-translation", "held"]
    assert tr.steps[2].scale == 0 and math.isinf(tr.steps[3].log_scale_sigma)
    # no translation: the camera turned in place
    assert np.allclose(tr.positions[3], tr.positions[2])
    assert _angle_deg(tr.rotations[2], tr.rotations[3]) > 0.5
    # the held scale is the previous one, and is said so in every output
    assert tr.steps[3].scale == tr.steps[1].scale
    rows = sq.csv_rows(tr)
    assert rows[4]["status"] == "held" and rows[4]["log_scale_sigma"] == ""
    d = tr.to_dict()
    assert d["pairs"][3]["status"] == "held" and d["pairs"][3]["log_scale_sigma"] is None


# ---------------------------------------------------------------------------
# inputs and outputs
# ---------------------------------------------------------------------------
def test_inputs_folder_list_pattern_and_errors(path_inst, tmp_path):
    seq = path_inst
    folder = tmp_path / "flows"
    folder.mkdir()
    names = []
    for k, f in enumerate(seq.flows[:3]):
        name = folder / f"flow_{k + 1}.flo"  # natural order: 1, 2, 10 ...
        fio.write_flo(name, f)
        names.append(name)
    a = sq.trajectory(str(folder), seq.camera)
    b = sq.trajectory([str(n) for n in names], seq.camera)
    c = sq.trajectory(str(folder / "flow_*.flo"), seq.camera)
    d = sq.trajectory(seq.flows[:3], seq.camera)
    for t in (b, c, d):
        assert np.abs(t.positions - a.positions).max() < 1e-9
    assert a.labels == (0, 1, 2, 3)
    with pytest.raises(ValueError, match="times has 3 entries"):
        sq.trajectory(seq.flows[:3], seq.camera, times=[0, 1, 2])
    with pytest.raises(ValueError, match="times= or fps="):
        sq.trajectory(seq.flows[:3], seq.camera, times=[0, 1, 2, 3], fps=5)
    with pytest.raises(ValueError, match="strictly increasing"):
        sq.trajectory(seq.flows[:3], seq.camera, times=[0, 1, 1, 3])
    t = sq.trajectory(seq.flows[:3], seq.camera, times=[10.0, 10.5, 11.25, 12.0])
    assert list(t.times) == [10.0, 10.5, 11.25, 12.0]
    with pytest.raises(TypeError, match="Camera"):
        sq.trajectory(seq.flows[:3], (100, 100, 40, 30))
    with pytest.raises(ValueError, match="unknown method"):
        sq.trajectory(seq.flows[:3], seq.camera, method="nope")
    with pytest.raises(ValueError, match="translation"):
        sq.trajectory(seq.flows[:3], seq.camera, method="bh-rotation")
    with pytest.raises(ValueError, match="fewer than two frames"):
        sq.trajectory(seq.flows[:0], seq.camera)
    with pytest.raises(FileNotFoundError, match="no file matches"):
        sq.trajectory(str(tmp_path / "none_*.flo"), seq.camera)
    with pytest.raises(ValueError, match="mask is"):
        sq.trajectory(seq.flows[:2], seq.camera, mask=np.ones((3, 3)))
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    fio.write_flo(mixed / "a.flo", seq.flows[0])
    fio.write_pnm(mixed / "b.pgm", np.zeros((60, 80), np.uint8))
    with pytest.raises(ValueError, match="both images and flow files"):
        sq.trajectory(str(mixed), seq.camera)
    other = np.zeros((2, 30, 40, 2), np.float32)
    with pytest.raises(ValueError, match="one size"):
        sq.trajectory([seq.flows[0], other[0]], seq.camera)
    # a failing pair is named (bh-ml2 refuses a zero field; auto calls it
    # model "none": the camera did not move)
    zero = np.zeros_like(seq.flows[0])
    with pytest.raises(sq.SequenceError, match="pair 1") as info:
        sq.trajectory([seq.flows[0], zero], seq.camera, method="bh-ml2")
    assert info.value.index == 1 and isinstance(info.value.cause, flowmotion.FlowmotionError)
    still = sq.trajectory([seq.flows[0], zero], seq.camera)
    assert [s.status for s in still.steps] == ["reference", "no-translation"]
    assert still.steps[1].motion.model == "none"


def test_writers_tum_csv_json(path_inst, tmp_path):
    tr = sq.trajectory(path_inst.flows[:3], path_inst.camera, fps=10)
    tum, csvp, jsn = tmp_path / "p.txt", tmp_path / "p.csv", tmp_path / "p.json"
    for p in (tum, csvp, jsn):
        tr.write(p)
    lines = tum.read_text().splitlines()
    assert lines[0].startswith("# timestamp tx ty tz qx qy qz qw")
    body = np.array([[float(v) for v in ln.split(" ")] for ln in lines[1:]])
    assert body.shape == (4, 8)
    assert np.array_equal(body[:, 0], tr.times) and np.array_equal(body[:, 1:4], tr.positions)
    assert np.array_equal(body[:, 4:], tr.quaternions)
    assert np.allclose(np.linalg.norm(body[:, 4:], axis=1), 1, atol=1e-15)
    import csv
    with open(csvp, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(sq.CSV_COLUMNS) and len(rows) == 4
    assert rows[0]["pair"] == "" and rows[1]["status"] == "reference"
    assert float(rows[2]["ratio"]) == tr.steps[1].ratio.ratio
    assert float(rows[3]["qw"]) == tr.quaternions[3][3]
    doc = json.loads(jsn.read_text())
    assert doc["format"] == "flowmotion-trajectory" and len(doc["poses"]) == 4
    assert doc["poses"][2]["quaternion"] == list(tr.quaternions[2])
    assert doc["pairs"][1]["motion"]["T"] == list(tr.steps[1].motion.T)
    # by format name, and refusals before the file is touched
    tr.write(tmp_path / "poses.dat", format="tum")
    assert (tmp_path / "poses.dat").read_text() == tum.read_text()
    keep = tmp_path / "old.xyz"
    keep.write_text("old")
    with pytest.raises(ValueError, match="cannot tell the format"):
        tr.write(keep)
    with pytest.raises(ValueError, match="format must be"):
        tr.write(tum, format="kitti")
    assert keep.read_text() == "old"
    # an interrupted write leaves the old file whole
    tum_old = tum.read_text()

    class Boom(Exception):
        pass

    real = sq.trajectory_text

    def bad(traj, fmt):
        raise Boom()

    sq.trajectory_text = bad
    try:
        with pytest.raises(Boom):
            tr.write(tum)
    finally:
        sq.trajectory_text = real
    assert tum.read_text() == tum_old


def test_plot_trajectory(path_inst, tmp_path):
    pytest.importorskip("matplotlib")
    tr = sq.trajectory(path_inst.flows[:3], path_inst.camera)
    out = tmp_path / "traj.png"
    sq.plot_trajectory(tr, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="cannot write a figure"):
        sq.plot_trajectory(tr, tmp_path / "traj.nope")


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------
def _cli(*argv):
    from flowmotion.cli import main
    return main([os.fspath(a) if isinstance(a, os.PathLike) else str(a) for a in argv])


def test_cli_trajectory_from_flow_files(path_disp, tmp_path, capsys):
    seq = path_disp
    folder = tmp_path / "flows"
    folder.mkdir()
    for k, f in enumerate(seq.flows):
        fio.write_flo(folder / f"f{k:03d}.flo", f)
    cam = seq.camera
    K = f"{cam.fx},0,{cam.cx},0,{cam.fy},{cam.cy},0,0,1"
    out = tmp_path / "poses.txt"
    assert _cli("trajectory", folder, "--K", K, "-o", out, "--fps", "25",
                "--no-progress") == 0
    err = capsys.readouterr().err
    assert f"{N + 1} poses" in err and "scale ratios" in err
    rmse, worst, est = _evo_ape(seq, out)
    path_length = np.linalg.norm(np.diff(seq.positions, axis=0), axis=1).sum()
    assert rmse / path_length < 3e-3
    assert np.allclose(est.timestamps, np.arange(N + 1) / 25)
    # CSV and JSON by the name, TUM on stdout
    assert _cli("trajectory", folder, "--K", K, "-o", tmp_path / "p.csv",
                "--no-progress") == 0
    assert (tmp_path / "p.csv").read_text().startswith("frame,t,tx,")
    assert _cli("trajectory", folder, "--K", K, "--format", "json", "--no-progress") == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["poses"]) == N + 1
    # failures: the old output stays, one line, exit 2
    old = out.read_text()
    fio.write_flo(folder / "f999.flo", seq.flows[0])
    (folder / "f999.flo").write_bytes(b"PIEH")  # truncated
    assert _cli("trajectory", folder, "--K", K, "-o", out, "--no-progress") == 2
    err = capsys.readouterr().err
    assert "f999.flo" in err and err.count("\n") == 1
    assert out.read_text() == old
    assert _cli("trajectory", folder, "--K", K, "-o", tmp_path / "p.xyz") == 2
    assert "cannot tell the format" in capsys.readouterr().err
    assert _cli("trajectory", folder, "--K", K, "--robust", "tukey", "--no-robust") == 2
    assert "not both" in capsys.readouterr().err


def test_cli_trajectory_says_when_the_scale_is_held(path_inst, tmp_path, capsys):
    seq = path_inst
    h, w = seq.flows.shape[1:3]
    rot = synth.motion_field(seq.camera, w, h, (0, 0, 0), (0.002, 0.02, 0.003),
                             np.ones((h, w)))
    noisy = (rot + np.random.default_rng(0).normal(0, 0.02, rot.shape)).astype(np.float32)
    names = []
    for k, f in enumerate([seq.flows[0], seq.flows[1], noisy, seq.flows[3]]):
        names.append(tmp_path / f"f{k}.npy")
        np.save(names[-1], f)
    cam = seq.camera
    out = tmp_path / "p.csv"
    assert _cli("trajectory", *names, "--fx", cam.fx, "--cx", cam.cx, "--cy", cam.cy,
                "-o", out, "--no-progress") == 0
    err = capsys.readouterr().err.splitlines()
    assert any(ln.startswith("flowmotion: warning: pair 3 (3 -> 4): the scale") for ln in err)
    assert "1 pair with an unknown scale (held); 1 without translation" in err[-1]
    assert [ln.split(",")[10] for ln in out.read_text().splitlines()[2:]] == \
        ["reference", "measured", "no-translation", "held"]


def test_cli_trajectory_video_timestamps(tmp_path, capsys):
    """A video (videomaker: a camera moving towards a textured plane at 1 %
    of the depth per frame, 25 frames/s): TUM timestamps are the pts, the
    speed is constant (every ratio 1 within 2 %, the plane's flow being
    smooth Horn-Schunck flow)."""
    pytest.importorskip("av")
    import videomaker

    import av

    tz = 0.3  # 3 % of the depth per frame, as test_video's clips
    t_step = np.array([(videomaker.FOE[0] - videomaker.CX) / videomaker.F * tz,
                       (videomaker.FOE[1] - videomaker.CY) / videomaker.F * tz, tz])
    frames = videomaker.frames_u8(8, t=t_step)
    if "ffv1" in av.codecs_available:
        clip = tmp_path / "clip.mkv"
        videomaker.encode(clip, frames, "ffv1", "gray", rate=25)
    else:
        clip = tmp_path / "clip.mp4"
        videomaker.encode(clip, frames, "libx264", "yuv420p", rate=25, options={"crf": "10"})
    out = tmp_path / "poses.txt"
    f = videomaker.F
    assert _cli("trajectory", clip, "--fx", f, "--method", "bh-translation", "--no-robust",
                "-o", out, "--no-progress") == 0
    assert _cli("trajectory", clip, "--fx", f, "--fps", "30") == 2
    assert "own timestamps" in capsys.readouterr().err
    body = np.array([[float(v) for v in ln.split()] for ln in out.read_text().splitlines()
                     if not ln.startswith("#")])
    assert np.allclose(body[:, 0], np.arange(8) / 25, atol=1e-9)
    steps = np.diff(body[:, 1:4], axis=0)
    speeds = np.linalg.norm(steps, axis=1)
    assert np.abs(speeds / speeds[0] - 1).max() < 0.02
    # the direction of travel is the focus of expansion's
    t = t_step / np.linalg.norm(t_step)
    assert math.degrees(math.acos(steps[-1] @ t / speeds[-1])) < 2.0


# ---------------------------------------------------------------------------
# Yosemite: constant motion
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def yosemite_trajectory():
    frames = YOSEMITE / "frames"
    if not (frames / "yos02.pgm").exists():
        pytest.skip("../shared/data/yosemite is not present")
    cam = flowmotion.Camera(324.2, 324.2, 157.5, 125.5)
    return sq.trajectory(str(frames), cam)


def test_yosemite_scale_ratios_are_one(yosemite_trajectory):
    """The fly-through has constant motion: every consecutive ratio is 1
    within 5 % (measured: 0.984..1.007 with robust bh-ml2) and within 3 of
    its sigmas of 1 where the estimates carry a covariance."""
    tr = yosemite_trajectory
    assert len(tr.steps) == 14
    assert [s.status for s in tr.steps] == ["reference"] + ["measured"] * 13
    r = tr.ratios[1:]
    assert np.abs(r - 1).max() < 0.05
    sig = tr.ratio_sigmas[1:]
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)
    if any(np.any(s.motion.cov) for s in tr.steps):
        assert np.all(np.abs(np.log(r)) < 3 * sig)
    # the path: straight (the FOE is fixed), 14 steps of about 1
    steps = np.linalg.norm(np.diff(tr.positions, axis=0), axis=1)
    assert np.abs(steps - 1).max() < 0.05


def test_yosemite_rotation_rate_is_constant(yosemite_trajectory):
    """Omega of every pair within 3 of its sigmas (Motion.cov) of the mean
    over the sequence (measured: |z| <= 2.0, 42 components); without a
    covariance, the spread itself: below 0.5 mrad/frame per component."""
    tr = yosemite_trajectory
    om = np.array([s.motion.omega for s in tr.steps])
    sig = np.array([sq._omega_sigma(s.motion) for s in tr.steps])
    dev = om - om.mean(axis=0)
    if np.all(sig > 0):
        assert np.abs(dev / sig).max() < 3.0
    assert np.abs(dev).max() < 5e-4  # measured 0.31 mrad/frame (Omega_z)
    # and it is the data README's rotation (1.4e-5, 1.77e-3, 3.07e-4) rad/frame
    assert np.abs(om.mean(axis=0) - [1.4e-5, 1.77e-3, 3.07e-4]).max() < 2e-4


def test_cli_trajectory_help_runs():
    r = subprocess.run([sys.executable, "-m", "flowmotion.cli", "trajectory", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "TUM" in r.stdout
