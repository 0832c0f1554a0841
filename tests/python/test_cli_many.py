"""`flowmotion estimate` over many flow files (issue 13, item 3): files,
folders and quoted patterns in natural order, .flo / KITTI PNG / .npy /
.npz, one CSV row or JSON line per file, a failing file recorded and the
others going on (or --stop-on-error), exit status 1 when any failed."""
import csv
import io
import json

import numpy as np
import pytest

import flowmotion
from flowmotion import cli
from flowmotion import io as fio
import reference as ref

W, H = 96, 72
CAM = flowmotion.Camera(100.0, 100.0, 47.5, 35.5)


def _truth(k):
    return ref.unit((0.1 * k - 0.5, 0.05, 1.0)), np.array([0.001, -0.002, 0.0005 * k])


def _field(k, w=W, h=H):
    T, omega = _truth(k)
    cam = flowmotion.Camera(100.0, 100.0, 0.5 * (w - 1), 0.5 * (h - 1))
    rng = np.random.default_rng(k)
    return ref.motion_field(w, h, cam, T, omega, ref.random_depth(rng, w, h, 2.0, 6.0)) \
        .astype(np.float32)


@pytest.fixture(scope="module")
def flows(tmp_path_factory):
    """flow0 .. flow11 in the four formats, named so that a plain sort would
    put flow10 before flow2; plus a hidden file and a non-flow file."""
    d = tmp_path_factory.mktemp("flows")
    for k in range(12):
        flow = _field(k)
        kind = k % 4
        if kind == 0:
            fio.write_flo(d / f"flow{k}.flo", flow)
        elif kind == 1:
            fio.write_npy_flow(d / f"flow{k}.npy", flow)
        elif kind == 2:
            np.savez_compressed(d / f"flow{k}.npz", flow=flow)
        else:
            fio.write_kitti_flow(d / f"flow{k}.png", flow)
    (d / ".hidden.flo").write_bytes(b"not read")
    (d / "notes.txt").write_text("not a flow file")
    return d


def run(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def _check_rows(rows, names):
    assert [r["file"] for r in rows] == names
    for r in rows:
        k = int(r["file"].rsplit("flow", 1)[1].split(".")[0])
        T, omega = _truth(k)
        got = np.array([float(r["T_x"]), float(r["T_y"]), float(r["T_z"])])
        # KITTI PNG stores 1/64 px steps: about 1e-3 rad of T; the others are float32
        assert ref.angle(got, T) < (2e-3 if r["file"].endswith(".png") else 1e-4), r["file"]
        assert r["error"] == ""


def test_folder_natural_order_csv(capsys, flows, tmp_path):
    out = tmp_path / "motion.csv"
    status, stdout, err = run(capsys, "estimate", flows, "--fx", "100", "-o", out)
    assert status == 0 and stdout == "", err
    rows = list(csv.DictReader(io.StringIO(out.read_text())))
    names = [str(flows / f"flow{k}.{('flo', 'npy', 'npz', 'png')[k % 4]}") for k in range(12)]
    _check_rows(rows, names)
    header = out.read_text().splitlines()[0].split(",")
    assert header == ["file", *cli.RECORD_COLUMNS, "error"]
    # the same on stdout without -o (several inputs: CSV, not the text summary)
    status, stdout, err = run(capsys, "estimate", flows, "--fx", "100")
    assert status == 0 and stdout == out.read_text()


def test_patterns_and_several_files(capsys, flows):
    status, out, err = run(capsys, "estimate", str(flows / "flow1*.np?"), flows / "flow3.png",
                           "--fx", "100", "--json")
    assert status == 0, err
    recs = [json.loads(line) for line in out.splitlines()]
    assert [r["file"] for r in recs] == [str(flows / n) for n in
                                         ("flow1.npy", "flow10.npz", "flow3.png")]
    assert all("error" not in r for r in recs)
    # one pattern matching one file is still a table: the pattern asked for files
    status, out, err = run(capsys, "estimate", str(flows / "flow0.f*"), "--fx", "100")
    assert status == 0 and out.startswith("file,method,T_x")
    # one file by name: the text summary, unless --csv
    status, out, _ = run(capsys, "estimate", flows / "flow0.flo", "--fx", "100")
    assert status == 0 and out.startswith(f"{flows / 'flow0.flo'}: 96x72, camera fx=100")
    status, out, _ = run(capsys, "estimate", flows / "flow0.flo", "--fx", "100", "--csv")
    assert status == 0 and out.splitlines()[1].startswith(f"{flows / 'flow0.flo'},auto,")


def test_failing_files_give_rows_and_status_1(capsys, flows, tmp_path):
    (tmp_path / "a0.flo").write_bytes((flows / "flow0.flo").read_bytes())
    (tmp_path / "a1.flo").write_bytes(b"PIEH short")
    fio.write_flo(tmp_path / "a2.flo", np.zeros((H, W, 2), np.float32))   # degenerate
    (tmp_path / "a3.npz").write_bytes((flows / "flow2.npz").read_bytes())
    status, out, err = run(capsys, "estimate", tmp_path, "--fx", "100",
                           "--method", "bh-translation")
    assert status == 1
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [r["file"].rsplit("/", 1)[1] for r in rows] == ["a0.flo", "a1.flo", "a2.flo",
                                                           "a3.npz"]
    assert rows[0]["error"] == "" and rows[3]["error"] == "" and rows[0]["T_x"] != ""
    assert rows[1]["error"].startswith(f"cannot read {str(tmp_path / 'a1.flo')!r}: file is 10 "
                                       f"bytes, too short")
    assert rows[1]["T_x"] == "" and rows[1]["method"] == ""
    assert rows[2]["error"].startswith(f"{tmp_path / 'a2.flo'}: ")
    lines = err.strip().splitlines()
    assert len(lines) == 3 and all("Traceback" not in line for line in lines)
    assert lines[0].startswith("flowmotion: error: cannot read")
    assert lines[-1] == "flowmotion: 2 of 4 files failed (their rows give the error)"
    # JSON lines: the error instead of the fields
    status, out, err = run(capsys, "estimate", tmp_path, "--fx", "100", "--json")
    recs = [json.loads(line) for line in out.splitlines()]
    assert status == 1 and set(recs[1]) == {"file", "error"}
    # a missing file named on the command line is a row too
    status, out, _ = run(capsys, "estimate", tmp_path / "a0.flo", tmp_path / "gone.flo",
                         "--fx", "100")
    rows = list(csv.DictReader(io.StringIO(out)))
    assert status == 1 and "no such file or folder" in rows[1]["error"]


def test_stop_on_error_keeps_the_old_output(capsys, flows, tmp_path):
    (tmp_path / "b.flo").write_bytes(b"PIEH short")
    out = tmp_path / "motion.csv"
    out.write_text("old\n")
    status, stdout, err = run(capsys, "estimate", flows / "flow0.flo", tmp_path / "b.flo",
                              flows / "flow1.npy", "--fx", "100", "-o", out,
                              "--stop-on-error")
    assert status == 2 and stdout == ""
    line = err.strip()
    assert len(line.splitlines()) == 1 and "b.flo" in line
    assert f"{str(out)!r} was not written (an old file is unchanged)" in line
    assert out.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_npz_key_and_sizes(capsys, tmp_path):
    flow = _field(3)
    np.savez(tmp_path / "two.npz", flow=flow, extra=flow)
    status, out, err = run(capsys, "estimate", tmp_path / "two.npz", "--fx", "100")
    assert status == 2 and "holds 2 arrays (extra, flow); choose one" in err
    status, out, err = run(capsys, "estimate", tmp_path / "two.npz", "--fx", "100",
                           "--npz-key", "flow", "--json")
    assert status == 0, err
    assert ref.angle(json.loads(out)["T"], _truth(3)[0]) < 1e-4
    # fields of different sizes in one run: a plan for each, cx, cy at each centre
    small = tmp_path / "sizes"
    small.mkdir()
    for k, (w, h) in enumerate([(96, 72), (64, 48), (96, 72), (80, 60)]):
        fio.write_flo(small / f"s{k}.flo", _field(k, w, h))
    status, out, err = run(capsys, "estimate", small, "--fx", "100")
    assert status == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [(r["width"], r["height"], r["camera_cx"]) for r in rows] == [
        ("96", "72", "47.5"), ("64", "48", "31.5"), ("96", "72", "47.5"), ("80", "60", "39.5")]
    for k, r in enumerate(rows):
        T = np.array([float(r[c]) for c in ("T_x", "T_y", "T_z")])
        assert ref.angle(T, _truth(k)[0]) < 1e-4
    # a calibration for one size: the other sizes' rows say so
    cal = tmp_path / "cam.json"
    cal.write_text('{"camera_matrix": [[100, 0, 47.5], [0, 100, 35.5], [0, 0, 1]], '
                   '"image_width": 96, "image_height": 72}')
    status, out, err = run(capsys, "estimate", small, "--calib", cal)
    rows = list(csv.DictReader(io.StringIO(out)))
    assert status == 1 and rows[0]["error"] == "" and rows[2]["error"] == ""
    assert "is for 96x72 images but the flow 's1.flo' is 64x48" in rows[1]["error"]


@pytest.mark.parametrize("argv,words", [
    (["{d}/nothing*.flo"], ["FLOW: no file matches the pattern"]),
    (["{empty}"], ["the folder", "holds no flow files"]),
    (["{d}", "--json", "--csv"], ["--json or --csv, not both"]),
    (["{d}", "-o", "{d}"], ["-o", "is a folder"]),
])
def test_bad_inputs_before_any_work(capsys, flows, tmp_path, argv, words):
    (tmp_path / "empty").mkdir()
    argv = [a.replace("{d}", str(flows)).replace("{empty}", str(tmp_path / "empty"))
            for a in argv]
    status, out, err = run(capsys, "estimate", *argv, "--fx", "100")
    assert status == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    for word in words:
        assert word in lines[0], lines[0]


def test_record_columns_cover_every_field():
    """Every field motion_record makes has its CSV columns in RECORD_COLUMNS
    (a field added without its columns fails here, not silently)."""
    flow = _field(2)
    with flowmotion.default_context().plan(W, H, CAM) as plan:
        for method in ("auto", "bh-general", "bh-translation", "bh-rotation", "subspace-whitened"):
            m = plan.estimate(flow, method=method)
            rec = cli.motion_record(m, CAM, W, H)
            flat = cli.flatten_record(rec)
            assert set(flat) <= set(cli.RECORD_COLUMNS), set(flat) - set(cli.RECORD_COLUMNS)
            json.dumps(rec)  # JSON-ready
    assert cli.flatten_record({"cov": [[1.0, 2.0, 3.0]] * 3, "v": [1, 2, 3, 4],
                               "camera": {"fx": 1.0}, "foe": None, "ok": True}) == {
        "cov_xx": "1.0", "cov_xy": "2.0", "cov_xz": "3.0", "cov_yx": "1.0", "cov_yy": "2.0",
        "cov_yz": "3.0", "cov_zx": "1.0", "cov_zy": "2.0", "cov_zz": "3.0",
        "v_0": 1, "v_1": 2, "v_2": 3, "v_3": 4, "camera_fx": "1.0", "ok": 1}
