"""The flowmotion command-line tool: in-process through flowmotion.cli.main
and once through the installed console script."""
import csv
import errno
import importlib.util
import inspect
import io
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import flowmotion
from flowmotion import cli
from flowmotion import io as fio
import reference as ref
from conftest import YOSEMITE
from test_io_atomic import small_disk  # noqa: F401 (a fixture: a 256 KiB tmpfs)

W, H = 96, 72
CAM = flowmotion.Camera(100.0, 100.0, 0.5 * (W - 1), 0.5 * (H - 1))
T_TRUE = ref.unit((0.2, -0.1, 1.0))
OMEGA_TRUE = np.array([0.002, -0.001, 0.003])
CAMERA_ARGS = ["--fx", "100"]           # fy = fx, principal point at the centre
# the reference motion of ../shared/data/yosemite/README.md
YOS_T = ref.unit((-0.0046, -0.1721, 0.9851))
YOS_OMEGA = np.array([1.4e-5, 1.77e-3, 3.07e-4])
YOS_FLO = YOSEMITE / "yos9_gt_new_correct_yos_sky2.flo"
YOS_MASK = YOSEMITE / "yos9_ground_mask.pgm"


def run(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def one_line_error(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("flowmotion: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A noise-free general-motion field written as .flo, with a mask."""
    rng = np.random.default_rng(7)
    depth = ref.random_depth(rng, W, H, 2.0, 6.0)
    flow = ref.motion_field(W, H, CAM, T_TRUE, OMEGA_TRUE, depth).astype(np.float32)
    d = tmp_path_factory.mktemp("cli")
    fio.write_flo(d / "scene.flo", flow)
    mask = np.ones((H, W), bool)
    mask[:10] = False
    fio.write_pnm(d / "mask.pgm", mask)
    return d, flow, mask


def test_estimate_json(capsys, synthetic):
    d, flow, mask = synthetic
    status, out, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS, "--method",
                           "bh-general", "--mask", d / "mask.pgm", "--json")
    assert status == 0, err
    rec = json.loads(out)
    assert rec["file"] == str(d / "scene.flo")
    assert rec["method"] == "bh-general" and rec["n_valid"] == mask.sum()
    assert ref.angle(rec["T"], T_TRUE) < 1e-4
    np.testing.assert_allclose(rec["omega"], OMEGA_TRUE, atol=1e-6)
    assert rec["camera"] == {"fx": 100.0, "fy": 100.0, "cx": 47.5, "cy": 35.5}
    # focus of expansion = (cx + fx Tx/Tz, cy + fy Ty/Tz)
    np.testing.assert_allclose(rec["foe"], [47.5 + 100 * 0.2, 35.5 - 100 * 0.1], atol=1e-2)
    # the same numbers as the Python API
    m = flowmotion.estimate(flow, CAM, method="bh-general", mask=mask)
    np.testing.assert_allclose(rec["T"], m.T, atol=1e-12)


def test_estimate_text_and_camera_options(capsys, synthetic):
    d, _, _ = synthetic
    status, out, err = run(capsys, "estimate", d / "scene.flo", "--fx", "100", "--fy", "100",
                           "--cx", "47.5", "--cy", "35.5", "--method", "subspace-whitened")
    assert status == 0, err
    assert "method subspace-whitened" in out and "T         = (" in out and "FOE" in out
    # --fov: f = (W/2) / tan(fov/2) = 100 px for fov = 2 atan(0.48)
    fov = np.degrees(2 * np.arctan(0.5 * W / 100.0))
    status, out, err = run(capsys, "estimate", d / "scene.flo", "--fov", repr(float(fov)), "--json",
                           "--method", "bh-general")
    assert status == 0, err
    rec = json.loads(out)
    assert rec["camera"]["fx"] == pytest.approx(100.0)
    assert ref.angle(rec["T"], T_TRUE) < 1e-4


def test_estimate_yosemite_bh_general(capsys, yosemite):
    status, out, err = run(capsys, "estimate", YOS_FLO, "--fx", "324.2", "--cx", "157.5",
                           "--cy", "125.5", "--method", "bh-general", "--mask", YOS_MASK,
                           "--json")
    assert status == 0, err
    rec = json.loads(out)
    assert rec["n_valid"] == 58911
    # README: bh-general within 0.002 deg of the reference (given to 4 decimals)
    assert np.degrees(ref.angle(rec["T"], YOS_T)) < 0.05
    np.testing.assert_allclose(rec["omega"], YOS_OMEGA, atol=1e-5)
    assert rec["foe"][0] == pytest.approx(156.0, abs=0.5)
    assert rec["foe"][1] == pytest.approx(68.9, abs=0.5)


def test_kitti_flow_input(capsys, synthetic, tmp_path):
    _, flow, _ = synthetic
    fio.write_kitti_flow(tmp_path / "k.png", flow)
    status, out, err = run(capsys, "estimate", tmp_path / "k.png", *CAMERA_ARGS, "--json",
                           "--method", "bh-general")
    assert status == 0, err
    assert ref.angle(json.loads(out)["T"], T_TRUE) < 0.01   # flow quantised to 1/64 px


# ------------------------------------------------------------- errors
def test_missing_file(capsys, tmp_path):
    status, out, err = run(capsys, "estimate", tmp_path / "absent.flo", *CAMERA_ARGS)
    assert status == 2 and out == ""
    line = one_line_error(err)
    assert line == f"flowmotion: error: cannot read {str(tmp_path / 'absent.flo')!r}: no such " \
                   f"file or folder"


def test_corrupt_file(capsys, synthetic, tmp_path):
    d, _, _ = synthetic
    (tmp_path / "cut.flo").write_bytes((d / "scene.flo").read_bytes()[:-4])
    status, _, err = run(capsys, "estimate", tmp_path / "cut.flo", *CAMERA_ARGS)
    assert status == 2
    line = one_line_error(err)
    assert "cut.flo" in line and "size mismatch" in line


def test_mask_of_the_wrong_size(capsys, synthetic, tmp_path):
    d, _, _ = synthetic
    fio.write_pnm(tmp_path / "small.pgm", np.ones((5, 5), bool))
    status, _, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS, "--mask",
                         tmp_path / "small.pgm")
    assert status == 2
    assert "5x5" in one_line_error(err)


@pytest.mark.parametrize("argv,words", [
    ([], ["required", "COMMAND"]),
    (["bogus"], ["invalid choice", "bogus"]),
    (["estimate"], ["required", "FLOW"]),
    (["estimate", "{flo}"], ["camera is needed", "--fx"]),
    (["estimate", "{flo}", "--fx", "100", "--fov", "60"], ["not both"]),
    (["estimate", "{flo}", "--fx", "-1"], ["--fx", "positive"]),
    (["estimate", "{flo}", "--fx", "abc"], ["--fx", "number"]),
    (["estimate", "{flo}", "--fx", "100", "--method", "nope"],
     ["--method", "'nope' is not a method", "expected one of bh-translation, bh-rotation"]),
    (["estimate", "{flo}", "--fx", "100", "--robust", "tukeyy"],
     ["--robust", "'tukeyy' is not a robust loss", "expected one of cauchy, huber, tukey"]),
    (["estimate", "{flo}", "--fx", "100", "--frobnicate"], ["unrecognized", "--frobnicate"]),
    (["estimate", "{flo}", "--fx", "100", "--spacing", "0", "--method", "subspace-biased"],
     ["spacing"]),
    (["plot", "{flo}", "--fx", "100"], ["required", "--output"]),
    (["frames", "{flo}", "--fx", "100"], ["at least two"]),
])
def test_bad_arguments(capsys, synthetic, argv, words):
    d, _, _ = synthetic
    argv = [a.replace("{flo}", str(d / "scene.flo")) for a in argv]
    status, out, err = run(capsys, *argv)
    assert status == 2 and out == ""
    line = one_line_error(err)
    for word in words:
        assert word in line, line


def test_help_and_version(capsys):
    status, out, _ = run(capsys, "--help")
    assert status == 0 and "estimate" in out and "devices" in out
    status, out, _ = run(capsys, "--version")
    assert status == 0 and out.strip() == f"flowmotion {flowmotion.__version__}"


def test_degenerate_flow_is_status_1(capsys, tmp_path):
    fio.write_flo(tmp_path / "zero.flo", np.zeros((H, W, 2), np.float32))
    status, out, err = run(capsys, "estimate", tmp_path / "zero.flo", *CAMERA_ARGS,
                           "--method", "bh-translation")
    assert status == 1 and out == ""
    one_line_error(err)


def _has_robust():
    return "robust" in inspect.signature(flowmotion.Plan.estimate).parameters


def test_robust_option(capsys, synthetic):
    d, _, _ = synthetic
    status, out, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS, "--method",
                           "bh-general", "--robust", "huber", "--json")
    if not _has_robust():
        assert status == 2 and out == ""
        assert "not available in this build" in one_line_error(err)
    else:
        assert status == 0, err
        assert ref.angle(json.loads(out)["T"], T_TRUE) < 1e-3


# ------------------------------------------------------------- devices
def test_devices(capsys):
    status, out, err = run(capsys, "devices")
    assert status == 0, err
    for line in flowmotion.list_devices():
        assert line in out
    assert f"default Context uses: {flowmotion.default_context().device_name}" in out


# ------------------------------------------------------------- plot
def test_plot(capsys, synthetic, tmp_path):
    pytest.importorskip("matplotlib")
    d, _, _ = synthetic
    status, out, err = run(capsys, "plot", d / "scene.flo", *CAMERA_ARGS, "--method",
                           "bh-general", "--mask", d / "mask.pgm", "-o", tmp_path / "p.png",
                           "--dpi", "60")
    assert status == 0, err
    assert out.strip() == f"wrote {tmp_path / 'p.png'}"
    img = fio.read_png(tmp_path / "p.png")  # matplotlib: 8-bit RGBA
    assert img.shape[1] > 200 and img.shape[0] > 100
    assert len(np.unique(img.reshape(-1, img.shape[2]), axis=0)) > 50  # not a blank canvas


def test_plot_without_matplotlib(capsys, synthetic, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    d, _, _ = synthetic
    status, _, err = run(capsys, "plot", d / "scene.flo", *CAMERA_ARGS, "-o",
                         tmp_path / "p.png")
    assert status == 2 and not (tmp_path / "p.png").exists()
    assert "pip install matplotlib" in one_line_error(err)


def test_colour_wheel_directions():
    from flowmotion.viz import color_wheel, flow_to_color

    wheel = color_wheel()
    assert wheel.shape == (55, 3)
    # Middlebury: right red, left cyan-ish, up blue-magenta; zero flow white
    f = np.array([[[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 0.0], [np.nan, 0.0]]])
    c = flow_to_color(f, max_flow=1.0).astype(int)
    assert c[0, 0].tolist() == [255, 0, 0]
    assert c[0, 1].tolist() == wheel[27].astype(int).tolist()    # fk = 27 exactly
    assert c[0, 3].tolist() == [255, 255, 255]
    assert c[0, 4].tolist() == [0, 0, 0]                          # invalid -> black
    assert c[0, 2, 2] == 255 and c[0, 2, 1] == 0                  # blue-magenta, no green
    # down: fk = 13.5, halfway between wheel[13] = (255, 221, 0) and wheel[14] = (255, 238, 0)
    down = flow_to_color(np.array([[[0.0, 1.0]]]), max_flow=1.0)
    assert down[0, 0].tolist() == [255, 229, 0]
    # half the maximum: halfway to white
    half = flow_to_color(np.array([[[0.5, 0.0], [1.0, 0.0]]]))   # max_flow = 1 from the data
    assert half[0, 0].tolist() == [255, 127, 127] and half[0, 1].tolist() == [255, 0, 0]
    # beyond max_flow the colour is darkened by 0.75
    c2 = flow_to_color(np.array([[[2.0, 0.0]]]), max_flow=1.0)
    assert c2[0, 0].tolist() == [191, 0, 0]


# ------------------------------------------------------------- frames
def _textured_frames(n, shift=(0.6, 0.3)):
    """Frames of a smooth random texture translating by ``shift`` px/frame."""
    rng = np.random.default_rng(3)
    big = rng.uniform(0, 255, (H // 4 + 8, W // 4 + 8))
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    frames = []
    for k in range(n):
        # bilinear sampling of the coarse texture (a smooth image), moved by k * shift
        sx = (xx - k * shift[0]) / 4.0 + 2
        sy = (yy - k * shift[1]) / 4.0 + 2
        x0, y0 = np.floor(sx).astype(int), np.floor(sy).astype(int)
        fx, fy = sx - x0, sy - y0
        img = ((1 - fx) * (1 - fy) * big[y0, x0] + fx * (1 - fy) * big[y0, x0 + 1]
               + (1 - fx) * fy * big[y0 + 1, x0] + fx * fy * big[y0 + 1, x0 + 1])
        frames.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return frames


@pytest.fixture
def frame_files(tmp_path):
    paths = []
    for k, img in enumerate(_textured_frames(5)):
        p = tmp_path / f"f{k}.pgm"
        fio.write_pnm(p, img)
        paths.append(p)
    return paths


def test_frames_without_flow_module(capsys, frame_files, monkeypatch):
    monkeypatch.delattr(flowmotion, "flow", raising=False)
    monkeypatch.setitem(sys.modules, "flowmotion.flow", None)
    status, out, err = run(capsys, "frames", *frame_files[:2], *CAMERA_ARGS)
    assert status == 2 and out == ""
    assert "flowmotion.flow.horn_schunck" in one_line_error(err)


def test_frames_csv_and_json(capsys, frame_files, tmp_path):
    pytest.importorskip("flowmotion.flow")
    status, out, err = run(capsys, "frames", *frame_files, *CAMERA_ARGS, "--method",
                           "bh-rotation", "--flow-dir", tmp_path, "--no-progress")
    assert status == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 4
    assert [r["pair"] for r in rows] == ["0", "1", "2", "3"]
    assert rows[1]["frame0"] == str(frame_files[1]) and rows[1]["frame1"] == str(frame_files[2])
    for r in rows:
        # a uniform shift (du, dv) of a centred camera is a rotation
        # omega_y = -du / f, omega_x = dv / f to first order ([BH] eq. 8)
        assert float(r["omega_y"]) == pytest.approx(-0.006, abs=0.002)
        assert float(r["omega_x"]) == pytest.approx(0.003, abs=0.002)
        assert int(r["n_valid"]) == W * H
    flows = sorted(tmp_path.glob("flow_*.flo"))
    assert len(flows) == 4 and fio.read_flo(flows[0]).shape == (H, W, 2)
    # JSON lines to a file, with the progress bar path (tqdm optional)
    status, out, err = run(capsys, "frames", *frame_files, *CAMERA_ARGS, "--json", "-o",
                           tmp_path / "rows.jsonl", "--method", "bh-rotation")
    assert status == 0, err
    recs = [json.loads(line) for line in (tmp_path / "rows.jsonl").read_text().splitlines()]
    assert len(recs) == 4 and recs[3]["pair"] == 3
    assert recs[0]["omega"][1] == pytest.approx(float(rows[0]["omega_y"]), rel=1e-9)


def test_frames_size_mismatch(capsys, frame_files, tmp_path):
    pytest.importorskip("flowmotion.flow")
    fio.write_pnm(tmp_path / "odd.pgm", np.zeros((10, 12), np.uint8))
    status, _, err = run(capsys, "frames", frame_files[0], tmp_path / "odd.pgm", *CAMERA_ARGS)
    assert status == 2
    assert "odd.pgm" in one_line_error(err)


# ------------------------------------------------------------- console script
def _console_script():
    exe = pathlib.Path(sys.executable).parent / ("flowmotion.exe" if os.name == "nt"
                                                 else "flowmotion")
    if exe.exists():
        return str(exe)
    return shutil.which("flowmotion")


def test_console_script(synthetic, tmp_path):
    exe = _console_script()
    if exe is None:
        pytest.skip("the flowmotion console script is not installed (pip install .)")
    d, _, _ = synthetic
    done = subprocess.run([exe, "estimate", str(d / "scene.flo"), *CAMERA_ARGS, "--method",
                           "bh-general", "--json"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert ref.angle(json.loads(done.stdout)["T"], T_TRUE) < 1e-4
    done = subprocess.run([exe, "estimate", str(tmp_path / "absent.flo"), *CAMERA_ARGS],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert "absent.flo" in one_line_error(done.stderr)


# ------------------------------------------------------------- issue 10
# Nothing is written before everything is checked; outputs are replaced
# atomically; errors are one plain line naming the input and what was expected.
OLD_CSV = "pair,frame0,frame1\n" + "".join(f"{i},a,b\n" for i in range(14))   # 15 lines


def _temporaries(folder):
    return [p.name for p in pathlib.Path(folder).iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("argv,words", [
    (["--robust", "tukeyy"], ["--robust", "'tukeyy' is not a robust loss", "cauchy, huber"]),
    ([], ["camera is needed", "--fx"]),                          # no --fx
    (["--method", "bh-nope"], ["--method", "'bh-nope' is not a method"]),
    (["--spacing", "0", "--method", "subspace-biased"], ["spacing"]),
    (["--mask", "{missing}"], ["cannot read", "absent.pgm", "no such file"]),
    (["--flow-dir", "{csv}"], ["--flow-dir", "exists and is not a folder"]),
])
def test_frames_checks_everything_before_writing(capsys, frame_files, tmp_path, argv, words):
    """Issue 10: `frames -o rows.csv` truncated the file first: a typo in
    --robust turned a 15-line CSV into its header, a missing --fx into an
    empty file."""
    pytest.importorskip("flowmotion.flow")
    out = tmp_path / "rows.csv"
    out.write_text(OLD_CSV)
    argv = [a.replace("{missing}", str(tmp_path / "absent.pgm")).replace("{csv}", str(out))
            for a in argv]
    fx = [] if argv == [] else CAMERA_ARGS
    status, stdout, err = run(capsys, "frames", *frame_files, *fx, *argv, "-o", out,
                              "--no-progress")
    assert status == 2 and stdout == ""
    line = one_line_error(err)
    for word in words:
        assert word in line, line
    assert out.read_text() == OLD_CSV
    assert not _temporaries(tmp_path)


def test_frames_checks_every_frame_before_computing(capsys, frame_files, tmp_path,
                                                    monkeypatch):
    """A missing, corrupt or odd-sized frame late in the list is found
    before the first pair is computed: no flow file, no output."""
    pytest.importorskip("flowmotion.flow")
    import flowmotion.flow as fm_flow

    calls = []
    real = fm_flow.horn_schunck
    monkeypatch.setattr(fm_flow, "horn_schunck", lambda *a, **k: calls.append(1) or real(*a, **k))
    out = tmp_path / "rows.csv"
    out.write_text(OLD_CSV)
    fio.write_pnm(tmp_path / "odd.pgm", np.zeros((10, 12), np.uint8))
    (tmp_path / "bad.pgm").write_bytes(b"P5 96 72 255\n" + bytes(100))
    (tmp_path / "empty").mkdir()
    cases = [(tmp_path / "gone.pgm", ["cannot read", "gone.pgm", "no such file or folder"]),
             (tmp_path / "odd.pgm", ["odd.pgm", "12x10", "96x72", "expected frames of one size"]),
             (tmp_path / "empty", ["the folder", "empty", "holds no images or videos"])]
    for bad, words in cases:
        flows = tmp_path / f"flows-{len(calls)}"
        status, stdout, err = run(capsys, "frames", *frame_files[:3], bad, *CAMERA_ARGS,
                                  "-o", out, "--flow-dir", flows, "--no-progress")
        assert status == 2 and stdout == "", err
        line = one_line_error(err)
        for word in words:
            assert word in line, line
        assert calls == [] and not flows.exists()
        assert out.read_text() == OLD_CSV
    # truncated data is found when the frame is read: the output stays as it was
    status, _, err = run(capsys, "frames", *frame_files[:3], tmp_path / "bad.pgm", *CAMERA_ARGS,
                         "-o", out, "--no-progress")
    assert status == 2
    line = one_line_error(err)
    assert "bad.pgm" in line and "truncated" in line and "was not written" in line
    assert out.read_text() == OLD_CSV and not _temporaries(tmp_path)


def test_frames_output_folder_missing_or_not_writable(capsys, frame_files, tmp_path):
    pytest.importorskip("flowmotion.flow")
    status, _, err = run(capsys, "frames", *frame_files[:2], *CAMERA_ARGS, "-o",
                         tmp_path / "nowhere" / "rows.csv")
    assert status == 2
    assert "does not exist" in one_line_error(err) and "nowhere" in err
    status, _, err = run(capsys, "frames", *frame_files[:2], *CAMERA_ARGS, "-o", tmp_path)
    assert status == 2 and "is a folder, expected a file name" in one_line_error(err)


def test_frames_creates_a_missing_flow_dir(capsys, frame_files, tmp_path):
    pytest.importorskip("flowmotion.flow")
    flows = tmp_path / "new" / "flows"
    status, out, err = run(capsys, "frames", *frame_files[:3], *CAMERA_ARGS, "--method",
                           "bh-rotation", "--flow-dir", flows, "-o", tmp_path / "rows.csv")
    assert status == 0, err
    assert sorted(p.name for p in flows.iterdir()) == ["flow_00000.flo", "flow_00001.flo"]
    assert len((tmp_path / "rows.csv").read_text().splitlines()) == 3


@pytest.mark.parametrize("failure", ["interrupt", "degenerate", "memory"])
def test_frames_failing_mid_sequence_keeps_the_old_output(capsys, frame_files, tmp_path,
                                                          monkeypatch, failure):
    """Rows stream into the temporary file; an interrupt or a failed pair
    discards them, the old file stays, the message says so."""
    pytest.importorskip("flowmotion.flow")
    import flowmotion.flow as fm_flow
    from flowmotion.errors import DegenerateError

    real = fm_flow.horn_schunck
    seen = []

    def flaky(*a, **k):
        seen.append(1)
        if len(seen) == 3:
            raise {"interrupt": KeyboardInterrupt(), "memory": MemoryError(),
                   "degenerate": DegenerateError("the flow is zero")}[failure]
        return real(*a, **k)

    monkeypatch.setattr(fm_flow, "horn_schunck", flaky)
    out = tmp_path / "rows.csv"
    out.write_text(OLD_CSV)
    status, stdout, err = run(capsys, "frames", *frame_files, *CAMERA_ARGS, "--method",
                              "bh-rotation", "-o", out, "--no-progress")
    line = err.strip()
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"{str(out)!r} was not written (an old file is unchanged)" in line
    if failure == "interrupt":
        assert status == 130 and line.startswith("flowmotion: interrupted")
    elif failure == "memory":
        assert status == 1 and "not enough memory to estimate the motion of pair 2" in line
    else:
        assert status == 1 and "pair 2 (" in line and "the flow is zero" in line
    assert out.read_text() == OLD_CSV
    assert not _temporaries(tmp_path)


def test_frames_sigkill_keeps_the_old_output(frame_files, tmp_path):
    """SIGKILL while rows stream into the temporary file: rows.csv is the old
    file (a hidden .rows.csv.*.tmp may stay, as documented)."""
    pytest.importorskip("flowmotion.flow")
    exe = _console_script()
    if exe is None:
        pytest.skip("the flowmotion console script is not installed (pip install .)")
    out = tmp_path / "rows.csv"
    out.write_text(OLD_CSV)
    many = [str(p) for p in frame_files] * 40       # 199 pairs: seconds of work
    child = subprocess.Popen([exe, "frames", *many, *CAMERA_ARGS, "--method", "bh-rotation",
                              "-o", str(out), "--no-progress"], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and child.poll() is None:
            tmp = [p for p in tmp_path.iterdir() if p.name.startswith(".rows.csv.")]
            if tmp and tmp[0].stat().st_size > 400:   # header and a few rows streamed
                break
            time.sleep(0.02)
        assert child.poll() is None, "the run ended before it could be killed"
    finally:
        child.kill()
        child.wait(timeout=60)
    assert child.returncode == -signal.SIGKILL
    assert out.read_text() == OLD_CSV


def test_messages_name_the_input(capsys, synthetic, tmp_path, monkeypatch):
    """Issue 10: errors said "FileNotFoundError: [Errno 2] ..." and
    "MemoryError: MemoryError"; now one plain line each."""
    d, _, _ = synthetic
    flo = d / "scene.flo"
    # MemoryError without a message while reading the input: status 2
    monkeypatch.setattr(fio, "read_flow", lambda path: (_ for _ in ()).throw(MemoryError()))
    status, _, err = run(capsys, "estimate", flo, *CAMERA_ARGS)
    assert status == 2
    assert one_line_error(err) == (f"flowmotion: error: cannot read {str(flo)!r}: not enough "
                                   f"memory for this flow field")
    monkeypatch.undo()
    # MemoryError while estimating: the computation failed, status 1
    monkeypatch.setattr(flowmotion.Plan, "estimate",
                        lambda *a, **k: (_ for _ in ()).throw(MemoryError()))
    status, _, err = run(capsys, "estimate", flo, *CAMERA_ARGS)
    assert status == 1
    assert one_line_error(err) == (f"flowmotion: error: not enough memory to estimate the "
                                   f"motion of {flo} ({W}x{H})")
    monkeypatch.undo()
    # a folder without flow files, a device, a corrupt mask
    status, _, err = run(capsys, "estimate", tmp_path, *CAMERA_ARGS)
    assert status == 2
    assert one_line_error(err) == (f"flowmotion: error: the folder {str(tmp_path)!r} holds no "
                                   f"flow files (.flo, .png, .npy, .npz)")
    status, _, err = run(capsys, "estimate", "/dev/zero", *CAMERA_ARGS)
    assert status == 2
    assert one_line_error(err).startswith(
        "flowmotion: error: cannot read '/dev/zero': is a character device, not a regular file")
    (tmp_path / "m.pgm").write_bytes(b"P5 96 72 255\n")
    status, _, err = run(capsys, "estimate", flo, *CAMERA_ARGS, "--mask", tmp_path / "m.pgm")
    assert status == 2
    assert one_line_error(err).startswith(f"flowmotion: error: cannot read "
                                          f"{str(tmp_path / 'm.pgm')!r}: ")


def test_mask_from_a_device_is_refused_at_once(synthetic):
    """Issue 10: `--mask /dev/zero` read without limit. A crash test: in a
    subprocess with a timeout, it must end at once with status 2."""
    exe = _console_script()
    if exe is None:
        pytest.skip("the flowmotion console script is not installed (pip install .)")
    d, _, _ = synthetic
    cases = [["estimate", str(d / "scene.flo"), "--mask", "/dev/zero"], ["estimate", "/dev/zero"]]
    if importlib.util.find_spec("matplotlib") is not None:  # plot needs it (the `plot` extra)
        cases.append(["plot", "/dev/zero", "-o", "/dev/null"])
    for argv in cases:
        done = subprocess.run([exe, *argv, *CAMERA_ARGS], capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 2, done.stderr
        assert "'/dev/zero': is a character device, not a regular file" in \
            one_line_error(done.stderr)


def test_plot_failure_keeps_the_old_picture(capsys, synthetic, tmp_path, monkeypatch):
    """plot wrote in place through savefig: a failure now leaves the old PNG."""
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure

    d, _, _ = synthetic
    png = tmp_path / "p.png"
    fio.write_png(png, np.zeros((4, 4), np.uint8))
    before = png.read_bytes()

    def broken(self, fname, **kwargs):
        fname.write(b"\x89PNG half a picture")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Figure, "savefig", broken)
    status, _, err = run(capsys, "plot", d / "scene.flo", *CAMERA_ARGS, "-o", png)
    assert status == 2
    assert one_line_error(err).startswith(f"flowmotion: error: cannot write {str(png)!r}: no "
                                          f"space left on the device")
    assert png.read_bytes() == before and not _temporaries(tmp_path)


def test_frames_output_on_a_full_disk(capsys, frame_files, small_disk):  # noqa: F811
    """The disk fills while the rows are written: one line naming the
    output, status 2, and the old rows.csv intact."""
    pytest.importorskip("flowmotion.flow")
    out = small_disk / "rows.csv"
    out.write_text(OLD_CSV)
    with open(small_disk / "filler", "wb", buffering=0) as f:
        with pytest.raises(OSError):
            while True:
                f.write(b"\0" * 4096)
    status, _, err = run(capsys, "frames", *frame_files, *CAMERA_ARGS, "--method",
                         "bh-rotation", "-o", out, "--no-progress")
    assert status == 2
    assert one_line_error(err) == (f"flowmotion: error: cannot write {str(out)!r}: no space "
                                   f"left on the device; {str(out)!r} was not written (an old "
                                   f"file is unchanged)")
    assert out.read_text() == OLD_CSV and not _temporaries(small_disk)


def test_no_motion_is_reported_as_such(capsys, tmp_path, frame_files):
    """Zero flow, and a frame compared with itself: the default method (auto)
    says "no motion" - no T, no "converged = yes" - and exits 0; JSON and
    CSV carry the model, the warning and flags by name."""
    fio.write_flo(tmp_path / "zero.flo", np.zeros((H, W, 2), np.float32))
    status, out, err = run(capsys, "estimate", tmp_path / "zero.flo", *CAMERA_ARGS)
    assert status == 0, err
    assert "model     = none (no motion)" in out and "T         = none" in out
    assert "converged" not in out and "warning: no motion" in out
    status, out, err = run(capsys, "estimate", tmp_path / "zero.flo", *CAMERA_ARGS, "--json")
    rec = json.loads(out)
    assert rec["model"] == "none" and rec["T"] == [0.0, 0.0, 0.0] and rec["T_sigma_deg"] is None
    assert rec["converged"] is None and rec["flags"] == [] and rec["alternatives"] == []
    assert any(w.startswith("no motion") for w in rec["warnings"])
    status, out, err = run(capsys, "frames", frame_files[0], frame_files[0], *CAMERA_ARGS,
                           "--json")
    assert status == 0, err
    rec = json.loads(out.splitlines()[0])
    assert rec["model"] == "none" and rec["converged"] is None, rec
    assert "has_translation" not in rec["flags"]


def test_trust_fields_in_every_output(capsys, synthetic, tmp_path):
    """The text names the model, T's 1-sigma error, the noise and the flags;
    "converged" appears only for iterative methods; CSV has the columns."""
    d, _, _ = synthetic
    status, out, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS)
    assert status == 0, err
    assert "method auto" in out and "model     = general" in out
    assert "deg (1 sigma)" in out and "noise     = " in out and "flags     = " in out
    assert "converged = yes" in out
    status, out, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS, "--method",
                           "subspace-whitened")
    assert status == 0 and "converged" not in out, out
    status, out, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS, "--json")
    rec = json.loads(out)
    assert rec["model"] == "general" and rec["T_sigma_deg"] >= 0 and rec["sigma_px"] >= 0
    assert "has_translation" in rec["flags"] and isinstance(rec["flag_bits"], int)
    assert ref.angle(rec["T"], T_TRUE) < 1e-4
    status, _, err = run(capsys, "estimate", d / "scene.flo", *CAMERA_ARGS, "-o",
                         tmp_path / "m.csv")
    assert status == 0, err
    row = next(csv.DictReader(open(tmp_path / "m.csv")))
    assert row["model"] == "general" and "has_translation" in row["flags"]
    assert row["n_alternatives"] == "0" and float(row["T_sigma_deg"]) >= 0
