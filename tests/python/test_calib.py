"""Calibration files (issue 13, item 1): flowmotion.io.read_calibration on
hand-written files of each format (tests/python/data/calib/, see its
README for where the layouts and numbers come from), the errors for
malformed ones, and the command line's --calib / --camera / --K."""
import json
import os
import pathlib

import numpy as np
import pytest

import flowmotion
from flowmotion import cli
from flowmotion import io as fio
from flowmotion.calib import Calibration
import reference as ref

DATA = pathlib.Path(__file__).resolve().parent / "data" / "calib"


def K(fx, fy, cx, cy):
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


def check(cal, K_expected, dist, size, fmt, camera=None):
    assert isinstance(cal, Calibration)
    np.testing.assert_array_equal(cal.K, K_expected)
    assert cal.dist == pytest.approx(dist, abs=0, rel=1e-15) and len(cal.dist) == len(dist)
    assert (cal.width, cal.height) == size
    assert cal.format == fmt and cal.camera == camera
    assert not cal.K.flags.writeable


OPENCV_K = K(5.2316486640390681e+02, 5.2489903427231402e+02, 3.1876271789484403e+02,
             2.4211337193117012e+02)
OPENCV_D = (-2.8461049035893345e-01, 1.0371513215542163e-01, 1.2055405457004547e-03,
            -3.9052146193427163e-04, -1.6804123441137431e-02)


# ------------------------------------------------------------------ formats
def test_opencv_yaml():
    """cv::FileStorage's '%YAML:1.0' header and !!opencv-matrix tags."""
    cal = fio.read_calibration(DATA / "opencv.yaml")
    check(cal, OPENCV_K, OPENCV_D, (640, 480), "opencv-yaml")
    assert cal.source == str(DATA / "opencv.yaml")
    assert cal.has_distortion and cal.distortion_text().startswith("k1=-0.28461, k2=0.103715")
    cal = fio.read_calibration(DATA / "opencv_pinhole.yaml")
    check(cal, K(120, 120, 79.5, 59.5), (0,) * 5, (160, 120), "opencv-yaml")
    assert not cal.has_distortion
    assert cal.to_camera() == flowmotion.Camera(120, 120, 79.5, 59.5)


def test_opencv_yaml_header_variants(tmp_path):
    """The same content with the standard directive, without one, and in
    OpenCV 2.4's style (no '---'), reads the same."""
    text = (DATA / "opencv.yaml").read_text()
    body = text.split("---\n", 1)[1]
    for variant in ("%YAML 1.1\n---\n" + body, body, "%YAML:1.0\n" + body):
        p = tmp_path / "v.yaml"
        p.write_text(variant)
        check(fio.read_calibration(p), OPENCV_K, OPENCV_D, (640, 480), "opencv-yaml")


def test_opencv_json_and_plain_json():
    check(fio.read_calibration(DATA / "opencv.json"), OPENCV_K, OPENCV_D, (640, 480), "json")
    check(fio.read_calibration(DATA / "plain.json"), K(718.856, 718.856, 607.1928, 185.2157),
          (0,) * 5, (1241, 376), "json")


def test_ros_and_kalibr():
    euroc0 = K(458.654, 457.296, 367.215, 248.375)
    d0 = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    check(fio.read_calibration(DATA / "camera_info.yaml"), euroc0, d0 + (0.0,), (752, 480),
          "ros-yaml")
    assert fio.read_calibration(DATA / "camera_info.yaml").model == "plumb_bob"
    for cam in ("cam0", 0, "0"):
        check(fio.read_calibration(DATA / "camchain.yaml", camera=cam), euroc0, d0 + (0.0,),
              (752, 480), "kalibr-yaml", "cam0")
    cal = fio.read_calibration(DATA / "camchain.yaml", camera=1)
    check(cal, K(457.587, 456.134, 379.999, 255.238),
          (-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05, 0.0), (752, 480),
          "kalibr-yaml", "cam1")
    with pytest.raises(ValueError, match=r"holds 2 cameras with different intrinsics "
                                         r"\(cam0, cam1\); choose one"):
        fio.read_calibration(DATA / "camchain.yaml")
    with pytest.raises(ValueError, match="has no camera 'cam7'; it holds cam0, cam1"):
        fio.read_calibration(DATA / "camchain.yaml", camera="cam7")


def test_euroc_sensor_yaml(tmp_path):
    p = tmp_path / "sensor.yaml"
    p.write_text("sensor_type: camera\ncamera_model: pinhole\n"
                 "intrinsics: [458.654, 457.296, 367.215, 248.375]\n"
                 "distortion_model: radial-tangential\n"
                 "distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n"
                 "resolution: [752, 480]\n")
    cal = fio.read_calibration(p)
    check(cal, K(458.654, 457.296, 367.215, 248.375),
          (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0), (752, 480), "kalibr-yaml")


def test_opencv_stereo_intrinsics():
    cal = fio.read_calibration(DATA / "stereo_intrinsics.yml", camera=2)
    check(cal, K(5.3480326845051309e+02, 5.3480326845051309e+02, 3.3455744527912015e+02,
                 2.4205324573376600e+02),
          (-1.6916358306948096e-01, -1.1214173641213163e-01, 0, 0, 0), (None, None),
          "opencv-yaml", 2)
    with pytest.raises(ValueError, match=r"\(1, 2\); choose one"):
        fio.read_calibration(DATA / "stereo_intrinsics.yml")


def test_kitti_cam_to_cam():
    p = DATA / "calib_cam_to_cam.txt"
    rect = K(7.215377e+02, 7.215377e+02, 6.095593e+02, 1.728540e+02)
    # rectified: every camera has the same K (P_rect's left 3 x 3), so none need be chosen
    check(fio.read_calibration(p), rect, (0,) * 5, (1242, 375), "kitti-cam-to-cam", 0)
    for cam in (2, "2", "02", "image_02"):
        check(fio.read_calibration(p, camera=cam), rect, (0,) * 5, (1242, 375),
              "kitti-cam-to-cam", 2)
    raw = fio.read_calibration(p, camera=2, rectified=False)
    check(raw, K(9.597910e+02, 9.569251e+02, 6.960217e+02, 2.241806e+02),
          (-3.691481e-01, 1.968681e-01, 1.353473e-03, 5.677587e-04, -6.770705e-02),
          (1392, 512), "kitti-cam-to-cam", 2)
    assert raw.model == "unrectified"
    with pytest.raises(ValueError, match=r"holds 4 cameras with different intrinsics "
                                         r"\(00, 01, 02, 03\)"):
        fio.read_calibration(p, rectified=False)
    with pytest.raises(ValueError, match="has no camera 7"):
        fio.read_calibration(p, camera=7)


def test_kitti_odometry():
    p = DATA / "calib.txt"
    k = K(7.188560000000e+02, 7.188560000000e+02, 6.071928000000e+02, 1.852157000000e+02)
    for cam in (None, 0, 2, "P3"):
        cal = fio.read_calibration(p, camera=cam)
        check(cal, k, (0,) * 5, (None, None), "kitti-odometry", 0 if cam is None else
              int(str(cam)[-1]))


def test_colmap_models():
    """Every supported model; the principal point moves by -0.5 px from
    COLMAP's pixel convention (top-left pixel centre at (0.5, 0.5)) to
    OpenCV's (at (0, 0))."""
    p = DATA / "cameras.txt"
    expect = {
        1: (K(2559.81, 2559.81, 1535.5, 1151.5), (0,) * 5, (3072, 2304), "SIMPLE_PINHOLE"),
        2: (K(2560.56, 2560.56, 1536.0, 1152.0), (0,) * 5, (3072, 2304), "PINHOLE"),
        3: (K(1650.2, 1650.2, 959.5, 539.5), (-0.0213, 0, 0, 0, 0), (1920, 1080),
            "SIMPLE_RADIAL"),
        4: (K(1650.2, 1650.2, 959.5, 539.5), (-0.0213, 0.0042, 0, 0, 0), (1920, 1080),
            "RADIAL"),
        5: (K(1012.5, 1010.25, 640.0, 360.0), (-0.11, 0.031, 0.0007, -0.0003, 0),
            (1280, 720), "OPENCV"),
    }
    for cid, (k, d, size, model) in expect.items():
        cal = fio.read_calibration(p, camera=cid)
        check(cal, k, d, size, "colmap", cid)
        assert cal.model == model
    with pytest.raises(fio.FormatError, match="line 9: camera 6 uses COLMAP's OPENCV_FISHEYE "
                                              "model, a fisheye/FOV model"):
        fio.read_calibration(p, camera=6)
    with pytest.raises(ValueError, match=r"holds 6 cameras with different intrinsics "
                                         r"\(1, 2, 3, 4, 5, 6\)"):
        fio.read_calibration(p)


def test_colmap_full_opencv_and_one_camera(tmp_path):
    p = tmp_path / "cameras.txt"
    p.write_text("1 FULL_OPENCV 640 480 500 501 320.5 240.5 0.1 0.01 0.001 0.002 0.003 "
                 "0.004 0.005 0.006\n")
    check(fio.read_calibration(p), K(500, 501, 320, 240),
          (0.1, 0.01, 0.001, 0.002, 0.003, 0.004, 0.005, 0.006), (640, 480), "colmap", 1)


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("text,words", [
    ("camera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n"
     "  data: [500, 0, 320, 0, 500, 240, 0, 0]\n", ["3 x 3 needs 9 numbers, 'data' has 8"]),
    ("camera_matrix: !!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n"
     "  data: [500, 2.5, 320, 0, 500, 240, 0, 0, 1]\n", ["skew K[0][1] = 2.5 is not 0"]),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 2]\n", ["expected a camera matrix"]),
    ("camera_matrix: [-500, 0, 320, 0, 500, 240, 0, 0, 1]\n", ["focal lengths must be positive"]),
    ("camera_matrix: [500, 0, .nan, 0, 500, 240, 0, 0, 1]\n", ["finite"]),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n"
     "distortion_coefficients: [0.1, 0.2, 0, 0, 0, 0.3]\n", ["expected 4, 5, 8, 12, 14"]),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ncamera_matrix: [1, 0, 0, 0, 1, 0, "
     "0, 0, 1]\n", ["the key 'camera_matrix' appears twice", "line 2"]),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: equidistant\n",
     ["fisheye"]),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\nimage_width: 640\n",
     ["image size is incomplete"]),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\nimage_width: 640.5\nimage_height: 3\n",
     ["image_width: expected a positive integer"]),
    ("focal: 500\n", ["no camera matrix", "found focal"]),
    ("camera_matrix: [500, 0, 320\n", ["not valid YAML", "line 2"]),
    ("%YAML:1.0\n---\nK: !!opencv-matrix [1, 2]\n", ["an !!opencv-matrix must be a mapping"]),
    ("K: !!python/object:os.system ls\n", ["not valid YAML", "python/object"]),
    ('{"camera_matrix": [500., 0., 320., 0., 500., 240., 0., 0., 1.]}',
     ["not valid JSON", "OpenCV before 3.3"]),
    ('{"camera_matrix": [500, 0, NaN, 0, 500, 240, 0, 0, 1]}', ["NaN is not a finite number"]),
    ('{"K": [500, 0, 320, 0, 500, 240, 0, 0, 1], "K": [1]}', ["'K' appears twice"]),
    ("P0: 1 0 2 0 0 1 3\n", ["line 1: P0: expected 12 numbers, got 7"]),
    ("S_00: 1392 512\nK_00: 1 0 2 0 1 3 0 0 1\nK_00: 1 0 2 0 1 3 0 0 1\n", ["K_00 appears twice"]),
    ("S_00: 1392 512\n", ["without any P_rect_xx or K_xx"]),
    ("1 PINHOLE 640 480 500 500 320\n", ["the PINHOLE model has 4 parameters"]),
    ("1 WEIRD 640 480 500 500 320\n", ["unknown COLMAP camera model 'WEIRD'"]),
    ("1 PINHOLE 640 480 500 500 320 240\n1 PINHOLE 640 480 500 500 320 240\n",
     ["line 2: camera 1 appears twice"]),
    ("", ["is empty"]),
])
def test_malformed_files(tmp_path, text, words):
    p = tmp_path / "cal.txt"
    p.write_text(text)
    with pytest.raises(fio.FormatError) as info:
        fio.read_calibration(p)
    message = str(info.value)
    assert message.startswith(str(p) + ": ")
    for word in words:
        assert word in message, message


def test_yaml_line_numbers_survive_the_opencv_header(tmp_path):
    """The '%YAML:1.0' line becomes a comment of the same length, so an
    error deeper in the file is reported at its own line."""
    text = (DATA / "opencv.yaml").read_text().replace("flags: 0", "flags: [0")
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    line = 1 + text.splitlines().index("flags: [0")
    with pytest.raises(fio.FormatError) as info:
        fio.read_calibration(p)
    assert str(info.value) == (f"{p}: not valid YAML: line {line + 1}, column 14: expected ',' "
                               f"or ']', but got ':' (while parsing a flow sequence at line "
                               f"{line})")


def test_bounded_reading(tmp_path):
    with pytest.raises(fio.FormatError, match="is a character device, not a regular file"):
        fio.read_calibration("/dev/zero")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(fio.FormatError, match="FIFO"):
        fio.read_calibration(tmp_path / "fifo")
    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.truncate((16 << 20) + 1)
    with pytest.raises(fio.FormatError, match="more than a calibration file can need"):
        fio.read_calibration(big)
    (tmp_path / "bin").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(fio.FormatError, match="not a text file"):
        fio.read_calibration(tmp_path / "bin")
    with pytest.raises(FileNotFoundError):
        fio.read_calibration(tmp_path / "absent.yaml")


def test_yaml_aliases_are_not_expanded(tmp_path):
    """'Billion laughs': SafeLoader keeps aliases as shared references and
    the reader looks at named keys only, so this is a quick FormatError."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    p = tmp_path / "laughs.yaml"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(fio.FormatError, match="no camera matrix"):
        fio.read_calibration(p)


def test_to_camera_keeps_distortion_and_checks_size():
    cal = fio.read_calibration(DATA / "opencv.yaml")
    cam = cal.to_camera()
    assert cam.dist == cal.dist and cam.has_distortion
    np.testing.assert_array_equal(cam.K, cal.K)
    cam = cal.to_camera(ignore_distortion=True)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (cal.fx, cal.fy, cal.cx, cal.cy)
    assert not cam.has_distortion
    cal.check_size(640, 480)
    with pytest.raises(ValueError, match="is for 640x480 images but the frames are 320x240"):
        cal.check_size(320, 240, "the frames are")
    assert "fx=523.165" in repr(cal) and "640x480" in repr(cal)


def test_single_camera_file_refuses_a_camera_name():
    with pytest.raises(ValueError, match="holds one camera"):
        fio.read_calibration(DATA / "opencv.yaml", camera=1)


# ------------------------------------------------------------------ CLI
W, H = 96, 72
CAM = flowmotion.Camera(100.0, 100.0, 47.5, 35.5)
T_TRUE = ref.unit((0.2, -0.1, 1.0))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    rng = np.random.default_rng(7)
    flow = ref.motion_field(W, H, CAM, T_TRUE, np.array([0.002, -0.001, 0.003]),
                            ref.random_depth(rng, W, H, 2.0, 6.0)).astype(np.float32)
    d = tmp_path_factory.mktemp("calib-cli")
    fio.write_flo(d / "scene.flo", flow)
    (d / "cam.yaml").write_text((DATA / "opencv_pinhole.yaml").read_text()
                                .replace("160", "96").replace("120", "72")
                                .replace("[ 72., 0., 79.5, 0., 72., 59.5", "[ 100., 0., 47.5, 0., 100., 35.5"))
    return d


def run(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_cli_calib_and_K_give_the_camera(capsys, scene):
    cal = fio.read_calibration(scene / "cam.yaml")
    assert cal.to_camera() == CAM and (cal.width, cal.height) == (W, H)
    results = []
    for camera in (["--calib", scene / "cam.yaml"], ["--K", "100,0,47.5,0,100,35.5,0,0,1"],
                   ["--K", *"100 0 47.5 0 100 35.5 0 0 1".split()],
                   ["--K", "100 0 47.5  0 100 35.5  0 0 1"], ["--fx", "100"]):
        status, out, err = run(capsys, "estimate", scene / "scene.flo", *camera, "--json")
        assert status == 0, (camera, err)
        rec = json.loads(out)
        assert rec["camera"] == {"fx": 100.0, "fy": 100.0, "cx": 47.5, "cy": 35.5}
        results.append(rec["T"])
    # --K before the input, as 9 arguments
    status, out, err = run(capsys, "estimate", "--K", *"100 0 47.5 0 100 35.5 0 0 1".split(),
                           scene / "scene.flo", "--json")
    assert status == 0, err
    results.append(json.loads(out)["T"])
    assert all(r == results[0] for r in results)
    assert ref.angle(results[0], T_TRUE) < 1e-4


@pytest.mark.parametrize("argv,words", [
    (["--calib", DATA / "opencv.yaml"],
     ["is for 640x480 images but the flow 'scene.flo' is 96x72"]),
    (["--calib", DATA / "opencv_pinhole.yaml"],
     ["is for 160x120 images but the flow 'scene.flo' is 96x72"]),
    (["--calib", DATA / "camchain.yaml"], ["holds 2 cameras", "--camera"]),
    (["--calib", DATA / "camchain.yaml", "--camera", "cam3"], ["has no camera 'cam3'"]),
    (["--calib", "{d}/absent.yaml"], ["cannot read", "absent.yaml", "no such file"]),
    (["--camera", "1", "--fx", "100"], ["--camera needs --calib"]),
    (["--calib", "{d}/cam.yaml", "--fx", "100"], ["give one camera: --calib and --fx/--fy"]),
    (["--K", "1,0,2,0,1,3,0,0,1", "--cx", "4"], ["--cx/--cy apply to --fx or --fov"]),
    (["--K", "100,0,47.5,0,100,35.5,0,0"], ["--K: expected 9 numbers", "got 8"]),
    (["--K", "100,1,47.5,0,100,35.5,0,0,1"], ["skew K[0][1] = 1 is not 0"]),
    (["--K", "100,0,47.5,0,100,35.5,0,0,x"], ["--K: expected 9 numbers", "'x'"]),
    (["--unrectified", "--fx", "100"], ["--unrectified needs --calib"]),
])
def test_cli_camera_errors(capsys, scene, argv, words):
    argv = [str(a).replace("{d}", str(scene)) for a in argv]
    status, out, err = run(capsys, "estimate", scene / "scene.flo", *argv)
    assert status == 2 and out == "", err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flowmotion: error: "), err
    for word in words:
        assert word in lines[0], lines[0]


def test_cli_plot_with_K_writes_the_format_of_its_name(capsys, scene, tmp_path):
    """plot takes the same camera options; `-o x.jpg` writes JPEG (it wrote
    PNG bytes under any name), `-o x.pdf` PDF."""
    pytest.importorskip("matplotlib")
    for name, magic in (("p.jpg", b"\xff\xd8\xff"), ("p.pdf", b"%PDF"), ("p.png", b"\x89PNG")):
        status, out, err = run(capsys, "plot", scene / "scene.flo", "--K",
                               "100,0,47.5,0,100,35.5,0,0,1", "-o", tmp_path / name, "--dpi",
                               "40")
        assert status == 0, err
        assert (tmp_path / name).read_bytes().startswith(magic), name
    img = fio.read_image(tmp_path / "p.jpg")
    assert img.ndim == 3 and img.shape[1] > 100
    status, _, err = run(capsys, "plot", scene / "scene.flo", "--calib", DATA / "opencv.yaml",
                         "-o", tmp_path / "q.png")
    assert status == 2 and "is for 640x480" in err and not (tmp_path / "q.png").exists()
