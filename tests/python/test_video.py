"""Video input (issue 13, item 2): small videos encoded here with PyAV itself
(tests/python/videomaker.py: a textured plane approached by a translating
camera, rendered exactly), decoded by flowmotion.frames: frame count,
timestamps, grey values, memory bounded whatever the length, and the
motion of the pairs through `flowmotion frames clip.mp4 --calib cam.yaml`
(the focus of expansion of the known translation)."""
import csv
import io
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

av = pytest.importorskip("av")

import flowmotion  # noqa: E402
from flowmotion import cli, frames as fr, io as fio  # noqa: E402
import videomaker as vm  # noqa: E402

CALIB = pathlib.Path(__file__).resolve().parent / "data" / "calib" / "opencv_pinhole.yaml"
N = 12
RATE = 25
# 3 % of the depth per frame: the flow is 0..3 px, so that the codecs' noise
# (PSNR about 40 dB) leaves the direction of translation well determined
TZ = 0.3
T = np.array([(vm.FOE[0] - vm.CX) / vm.F * TZ, (vm.FOE[1] - vm.CY) / vm.F * TZ, TZ])

# name, codec, pixel format, encoder options
CODECS = [
    ("x264.mp4", "libx264", "yuv420p", {"crf": "10"}),
    ("x264.mkv", "libx264", "yuv420p", {"crf": "10"}),
    ("mpeg4.mp4", "mpeg4", "yuv420p", {"qmin": "1", "qmax": "2"}),
    ("mjpeg.avi", "mjpeg", "yuvj420p", {"qmin": "1", "qmax": "2"}),
]


def _have(codec):
    return codec in av.codecs_available


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    frames = vm.frames_u8(N, t=T)
    made = {}
    for name, codec, pix, options in CODECS + [("ffv1.mkv", "ffv1", "gray", {})]:
        if _have(codec):
            vm.encode(d / name, frames, codec, pix, rate=RATE, options=options)
            made[name] = d / name
    if _have("ffv1"):
        vm.encode(d / "ffv1_rgb.mkv", frames, "ffv1", "bgr0", rate=RATE, colour=True)
        made["ffv1_rgb.mkv"] = d / "ffv1_rgb.mkv"
    return d, frames, made


def _clip(clips, name):
    if name not in clips[2]:
        pytest.skip(f"this FFmpeg has no encoder for {name}")
    return clips[2][name]


@pytest.mark.parametrize("name", [c[0] for c in CODECS])
def test_frame_count_and_timestamps(clips, name):
    path = _clip(clips, name)
    assert fr.is_video(path)
    info = fr.video_info(path)
    assert (info.width, info.height) == (vm.W, vm.H) and info.fps == RATE
    assert info.frames in (N, None)           # Matroska does not store a count
    got = list(fr.video_frames(path))
    assert [f.index for f in got] == list(range(N))
    # pts * time_base: 1/12800 (MP4), 1/1000 (MKV), 1/25 (AVI) all hold k/25 exactly
    np.testing.assert_allclose([f.time for f in got], np.arange(N) / RATE, rtol=0, atol=1e-12)
    for f in got:
        assert f.image.dtype == np.float32 and f.image.shape == (vm.H, vm.W)
        assert f.image.flags.owndata or f.image.base is None or f.image.base.flags.owndata
    assert len(list(fr.video_frames(path, max_frames=5))) == 5


def test_ntsc_rate_timestamps(tmp_path):
    if not _have("mpeg4"):
        pytest.skip("no mpeg4 encoder")
    from fractions import Fraction

    frames = vm.frames_u8(6, t=T)
    vm.encode(tmp_path / "ntsc.mp4", frames, "mpeg4", "yuv420p", rate=Fraction(30000, 1001))
    times = [f.time for f in fr.video_frames(tmp_path / "ntsc.mp4")]
    np.testing.assert_allclose(times, np.arange(6) * 1001 / 30000, rtol=0, atol=1e-9)


def test_lossless_video_gives_the_frames(clips):
    """FFV1 is lossless: the grey frames are the encoded ones exactly (the
    Y plane of a grey video); RGB video gives the BT.601 luma."""
    _, frames, _ = clips
    got = [f.image for f in fr.video_frames(_clip(clips, "ffv1.mkv"))]
    assert len(got) == N
    for a, b in zip(got, frames):
        np.testing.assert_array_equal(a, b.astype(np.float32))
    rgb = [f.image for f in fr.video_frames(_clip(clips, "ffv1_rgb.mkv"))]
    for a, b in zip(rgb, frames):
        r, g, bl = b, np.clip(b * 0.9 + 10, 0, 255).astype(np.uint8), 255 - b
        expect = 0.299 * r + 0.587 * g.astype(np.float64) + 0.114 * bl
        np.testing.assert_allclose(a, expect, atol=1e-3, rtol=0)


def _run(capsys, *argv):
    status = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def _foe(row):
    return float(row["foe_x"]), float(row["foe_y"])


@pytest.mark.parametrize("name", [c[0] for c in CODECS] + ["ffv1.mkv"])
def test_frames_command_recovers_the_focus_of_expansion(capsys, clips, name):
    """`flowmotion frames clip --calib cam.yaml`: one row per pair with the
    times, and the FOE of the known translation.  The camera only
    translates, so bh-translation is the estimator (a fronto-parallel
    plane seen over 67 degrees leaves translation and rotation nearly
    confusable for the general-motion methods).  On the lossless frames
    the pipeline (Horn-Schunck, bh-translation) is within 0.9 px of the
    truth on every pair and 0.6 px on the mean (its own bias: measured, not
    derived); the codecs add noise of about 40 dB PSNR, measured at up to
    1.4 px on single pairs.  The bounds below are about twice those."""
    path = _clip(clips, name)
    status, out, err = _run(capsys, "frames", path, "--calib", CALIB, "--method",
                            "bh-translation")
    assert status == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == N - 1
    assert [int(r["frame0"]) for r in rows] == list(range(N - 1))
    assert [int(r["frame1"]) for r in rows] == list(range(1, N))
    np.testing.assert_allclose([float(r["t0"]) for r in rows], np.arange(N - 1) / RATE,
                               atol=1e-12)
    np.testing.assert_allclose([float(r["t1"]) for r in rows], np.arange(1, N) / RATE,
                               atol=1e-12)
    assert {r["camera_fx"] for r in rows} == {"120.0"} and rows[0]["camera_cx"] == "79.5"
    foe = np.array([_foe(r) for r in rows])
    err_px = np.abs(foe - np.array(vm.FOE))
    lossless = name == "ffv1.mkv"
    assert err_px.max() < (1.5 if lossless else 3.0), foe
    assert np.abs(foe.mean(axis=0) - np.array(vm.FOE)).max() < (1.0 if lossless else 1.5)


def test_lossless_video_equals_the_same_frames_as_images(capsys, clips, tmp_path):
    """The video path and the image path give the same numbers for the same
    frames: PNG files of the frames, as a folder and as a pattern."""
    _, frames, _ = clips
    path = _clip(clips, "ffv1.mkv")
    for k, img in enumerate(frames[:5]):
        fio.write_png(tmp_path / f"frame{k}.png", img)
    status, out, err = _run(capsys, "frames", path, "--calib", CALIB, "--json")
    assert status == 0, err
    video = [json.loads(line) for line in out.splitlines()][:4]
    for inputs in ([tmp_path], [str(tmp_path / "frame*.png")],
                   [tmp_path / f"frame{k}.png" for k in range(5)]):
        status, out, err = _run(capsys, "frames", *inputs, "--calib", CALIB, "--json")
        assert status == 0, err
        images = [json.loads(line) for line in out.splitlines()]
        assert len(images) == 4
        for v, i in zip(video, images):
            assert v["T"] == i["T"] and v["omega"] == i["omega"]
            assert i["t0"] is None and i["frame0"].endswith(".png")


def test_frames_command_options_with_video(capsys, clips, tmp_path):
    path = _clip(clips, "x264.mp4")
    out = tmp_path / "rows.jsonl"
    status, stdout, err = _run(capsys, "frames", path, "--K", "120,0,79.5,0,120,59.5,0,0,1",
                               "--json", "-o", out, "--flow-dir", tmp_path / "flows",
                               "--method", "bh-translation")
    assert status == 0 and stdout == "", err
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(recs) == N - 1 and recs[0]["t0"] == 0.0 and recs[0]["t1"] == 0.04
    assert len(list((tmp_path / "flows").iterdir())) == N - 1
    # a calibration made for another size is refused before any work
    status, _, err = _run(capsys, "frames", path, "--calib",
                          pathlib.Path(CALIB).parent / "camera_info.yaml")
    assert status == 2 and "is for 752x480 images but the frames are 160x120" in err
    (tmp_path / "big.yaml").write_text(pathlib.Path(CALIB).read_text()
                                       .replace("160", "320").replace("120,", "240,"))
    status, _, err = _run(capsys, "frames", path, "--calib", tmp_path / "big.yaml")
    assert status == 2
    assert "is for 320x120 images but the frames are 160x120" in err


def test_progress_bar_total(clips):
    """tqdm is a dependency of the command line: the bar counts pairs
    (the video's frames - 1 where the header says, else open-ended)."""
    import argparse

    bar = cli._progress(argparse.Namespace(no_progress=False), N - 1, "pair", "x")
    try:
        assert bar.total == N - 1
    finally:
        bar.close()
    assert cli._progress(argparse.Namespace(no_progress=True), 3, "pair", "x") is None


# ------------------------------------------------------------------ bounds
_MEMORY_CHILD = r"""
import sys
from flowmotion.frames import video_frames

def peak_kib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])

it = video_frames(sys.argv[1])
next(it), next(it)          # the decoder and its buffers are set up
base = peak_kib()
n = 2
for frame in it:
    n += 1
print(n, peak_kib() - base)
"""


def _rolling_clip(path, n, w=320, h=240):
    """n frames of a random texture moving one pixel a frame (cheap)."""
    rng = np.random.default_rng(4)
    tex = rng.integers(0, 256, (h, w + n)).astype(np.uint8)
    vm.encode(path, [np.ascontiguousarray(tex[:, k:k + w]) for k in range(n)], "mpeg4",
              "yuv420p", options={"qmin": "2", "qmax": "8"})


def test_memory_does_not_grow_with_length(tmp_path):
    """Decoding streams: the peak RSS over 300 frames of 320 x 240 grows by
    no more than over 30 (keeping the frames would take 300 x 0.3 MB =
    92 MB).  Each length in its own process."""
    if not _have("mpeg4"):
        pytest.skip("no mpeg4 encoder")
    growth = {}
    for n in (30, 300):
        _rolling_clip(tmp_path / f"r{n}.mp4", n)
        done = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(tmp_path / f"r{n}.mp4")],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        count, kib = map(int, done.stdout.split())
        assert count == n
        growth[n] = kib
    assert growth[300] - growth[30] < 12 * 1024, growth   # < 12 MiB, 40 frames' worth


def test_pixel_limit_before_decoding(clips, monkeypatch):
    path = _clip(clips, "x264.mp4")
    monkeypatch.setattr(fio, "MAX_PIXELS", vm.W * vm.H - 1)
    with pytest.raises(fio.SizeLimitError, match="the video header declares 160 x 120"):
        fr.video_info(path)
    with pytest.raises(fio.SizeLimitError):
        next(fr.video_frames(path))


def test_bad_videos(capsys, clips, tmp_path):
    path = _clip(clips, "x264.mp4")
    data = path.read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) // 2])   # the index (moov) is lost
    (tmp_path / "junk.mp4").write_bytes(b"\0\0\0\x18ftypisom" + bytes(range(256)) * 8)
    for bad in ("cut.mp4", "junk.mp4"):
        with pytest.raises(fio.FormatError, match=f"{bad}: not a video FFmpeg can read"):
            fr.video_info(tmp_path / bad)
        status, out, err = _run(capsys, "frames", tmp_path / bad, "--fx", "100")
        assert status == 2 and out == ""
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"flowmotion: error: cannot read "
                                                       f"{str(tmp_path / bad)!r}: not a video")
    os.mkfifo(tmp_path / "fifo.mp4")
    with pytest.raises(fio.FormatError, match="FIFO"):
        fr.video_info(tmp_path / "fifo.mp4")
    # a video among images, one frame only
    status, _, err = _run(capsys, "frames", path, path, "--fx", "100")
    assert status == 2 and "is a video: give one video on its own" in err
    vm.encode(tmp_path / "one.mp4", vm.frames_u8(1), "mpeg4", "yuv420p")
    status, _, err = _run(capsys, "frames", tmp_path / "one.mp4", "--fx", "100")
    assert status == 2 and "holds 1 frame; expected at least two" in err


def test_audio_only_file(tmp_path):
    path = tmp_path / "sound.mkv"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("pcm_s16le", rate=8000)
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16",
                                           layout="mono")
        frame.sample_rate = 8000
        for packet in stream.encode(frame):
            out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    with pytest.raises(fio.FormatError, match="holds no video stream"):
        fr.video_info(path)


def test_without_pyav(capsys, clips, monkeypatch):
    path = _clip(clips, "x264.mp4")
    monkeypatch.setitem(sys.modules, "av", None)
    with pytest.raises(fio.MissingDependencyError,
                       match=r"pip install 'flowmotion\[video\]'"):
        next(fr.video_frames(path))
    status, out, err = _run(capsys, "frames", path, "--fx", "100")
    assert status == 2 and out == ""
    assert err.strip() == ("flowmotion: error: reading video needs PyAV (FFmpeg), the optional "
                           "extra 'video': pip install 'flowmotion[video]'")
