"""Writers never destroy data (issue 10, section 6): every writer of
flowmotion.io (and viz.plot_motion) goes through io.atomic_write, so a full
disk, a failed overwrite or a SIGKILL mid-write leaves the destination
either as it was or complete, never truncated, and the error names it.

The full disk is simulated three ways: a 256 KiB tmpfs (mounted when the
tests run as root and mounting is allowed, else skipped), RLIMIT_FSIZE in a
subprocess (writes past the limit fail with EFBIG, on any file system and
without privileges), and an fsync that reports ENOSPC (as a file system with
delayed allocation does)."""
import errno
import os
import pathlib
import stat
import subprocess
import sys

import numpy as np
import pytest

from flowmotion import io as fio

H, W = 40, 50


def _flow(seed=1, h=H, w=W):
    return np.random.default_rng(seed).uniform(-20, 20, (h, w, 2)).astype(np.float32)


# every writer with an argument that makes a file of some kilobytes, and a
# reader that says whether what is on disk is that file
def _img8(seed):
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3)).astype(np.uint8)


def _img16(seed):
    return np.random.default_rng(seed).integers(0, 65536, (H, W)).astype(np.uint16)


def _kitti(seed):
    return np.round(_flow(seed) * 64) / 64


def _small(make):
    """The same kind of content, 4 x 5 pixels: an old file smaller than the new."""
    return lambda seed: make(seed)[:4, :5]


WRITERS = {
    "write_flo": (fio.write_flo, _flow, fio.read_flo, "a.flo"),
    "write_pnm": (fio.write_pnm, _img8, fio.read_pnm, "a.ppm"),
    "write_png8": (fio.write_png, _img8, fio.read_png, "a.png"),
    "write_png16": (fio.write_png, _img16, fio.read_png, "a.png"),
    "write_kitti_flow": (fio.write_kitti_flow, _kitti, fio.read_kitti_flow, "k.png"),
    "write_flow": (fio.write_flow, _flow, fio.read_flow, "f.flo"),
    "write_image": (fio.write_image, _img16, fio.read_image, "i.pgm"),
}


def _no_temporaries(folder):
    left = [p.name for p in pathlib.Path(folder).iterdir() if p.name.endswith(".tmp")]
    assert not left, left


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_writer_round_trip_and_no_leftovers(tmp_path, name):
    write, make, read, fname = WRITERS[name]
    path = tmp_path / fname
    write(path, make(1))
    write(path, make(2))                       # an overwrite
    np.testing.assert_array_equal(read(path), make(2))
    _no_temporaries(tmp_path)


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_failed_fsync_keeps_the_old_file(tmp_path, name, monkeypatch):
    """ENOSPC at fsync (delayed allocation): the old file is intact, the
    temporary file gone, and the error names the destination."""
    write, make, read, fname = WRITERS[name]
    path = tmp_path / fname
    write(path, make(1))
    before = path.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as info:
        write(path, make(2))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert str(path) in str(info.value)
    monkeypatch.undo()
    assert path.read_bytes() == before
    _no_temporaries(tmp_path)


def test_exception_inside_the_block_keeps_the_old_file(tmp_path):
    """An error or an interrupt while the content is being produced."""
    path = tmp_path / "x.flo"
    fio.write_flo(path, _flow(1))
    before = path.read_bytes()
    for exc in (ValueError("bad data"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with fio.atomic_write(path) as f:
                f.write(b"PIEH partial")
                raise exc
        assert path.read_bytes() == before
    _no_temporaries(tmp_path)


def test_bad_array_never_touches_the_file(tmp_path):
    """Issue 10: a failed overwrite destroyed a valid .flo."""
    path = tmp_path / "x.flo"
    fio.write_flo(path, _flow(1))
    before = path.read_bytes()
    for bad in (np.zeros((3, 4)), np.array([["a", "b"]] * 2).reshape(1, 2, 2),
                np.zeros((0, 3, 2))):
        with pytest.raises((ValueError, TypeError)):
            fio.write_flo(path, bad)
    assert path.read_bytes() == before


def test_atomic_write_text_permissions_links_and_special_files(tmp_path):
    path = tmp_path / "rows.csv"
    with fio.atomic_write(path, "w", newline="") as f:
        f.write("a,b\r\n1,2\n")
    assert path.read_bytes() == b"a,b\r\n1,2\n"
    os.chmod(path, 0o640)                       # an overwrite keeps the permissions
    with fio.atomic_write(path, "w") as f:
        f.write("new\n")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640 and path.read_text() == "new\n"
    link = tmp_path / "link.csv"                # a link is written through
    link.symlink_to(path)
    with fio.atomic_write(link, "w") as f:
        f.write("through\n")
    assert link.is_symlink() and path.read_text() == "through\n"
    with fio.atomic_write("/dev/null") as f:    # a device is written, not replaced
        f.write(b"gone")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    with pytest.raises(IsADirectoryError):
        fio.write_flo(tmp_path, _flow(1))
    with pytest.raises(FileNotFoundError) as info:
        fio.write_flo(tmp_path / "missing" / "x.flo", _flow(1))
    assert info.value.filename == str(tmp_path / "missing" / "x.flo")
    with pytest.raises(ValueError, match="mode"):
        with fio.atomic_write(path, "a"):
            pass
    _no_temporaries(tmp_path)


# ------------------------------------------------------------ a full disk
@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs (needs root and permission to mount)."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_full_disk_tmpfs(small_disk, name):
    """Issue 10: a full disk left truncated files (4096 of 24588 bytes). The
    old file is small, the disk is full: the new one cannot be written."""
    write, make, read, fname = WRITERS[name]
    path = small_disk / fname
    write(path, _small(make)(1))
    before = path.read_bytes()
    with open(small_disk / "filler", "wb", buffering=0) as f:   # fill the disk
        with pytest.raises(OSError, match="No space"):
            while True:
                f.write(b"\0" * 4096)
    with pytest.raises(OSError) as info:
        write(path, make(2))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert path.read_bytes() == before
    _no_temporaries(small_disk)


_FSIZE_CHILD = """
import resource, signal, sys
import numpy as np
from flowmotion import io as fio
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG instead of a signal
resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT_BYTES, resource.RLIM_INFINITY))
rng = np.random.default_rng(2)
flow = rng.uniform(-20, 20, (40, 50, 2)).astype(np.float32)
img = rng.integers(0, 65536, (40, 50, 3)).astype(np.uint16)
try:
    WRITE
except OSError as exc:
    print(exc.errno, exc.filename)
"""


@pytest.mark.parametrize("write", [
    "fio.write_flo(PATH, flow)", "fio.write_pnm(PATH, img)", "fio.write_png(PATH, img)",
    "fio.write_kitti_flow(PATH, np.round(flow * 64) / 64)",
    "fio.write_png(PATH, (img >> 8).astype(np.uint8))"])
def test_full_disk_file_size_limit(tmp_path, write):
    """RLIMIT_FSIZE of 4096 bytes: the writer fails with EFBIG naming the
    file, and the old (small) file is intact."""
    path = tmp_path / "out.bin"
    path.write_bytes(b"old content")
    code = _FSIZE_CHILD.replace("LIMIT_BYTES", "4096").replace("WRITE", write.replace(
        "PATH", repr(str(path))))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(errno.EFBIG), str(path)]
    assert path.read_bytes() == b"old content"
    _no_temporaries(tmp_path)


# ------------------------------------------------------------ SIGKILL
_KILL_CHILD = """
import os, signal, sys, time
import numpy as np
from flowmotion import io as fio
path = sys.argv[1]
flows = [np.random.default_rng(s).uniform(-20, 20, (1000, 1000, 2)).astype(np.float32)
         for s in (1, 2)]
fio.write_flo(path, flows[0])
for k in range(20):
    pid = os.fork()
    if pid == 0:  # the writer: rewrite the file, alternating contents, until killed
        i = k
        while True:
            i += 1
            fio.write_flo(path, flows[i % 2])
    time.sleep(0.011 + 0.0173 * k)  # 20 points spread over the write loop
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    try:
        back = fio.read_flo(path)
    except fio.FormatError as exc:
        print("broken after kill", k, exc)
        sys.exit(1)
    if not any(np.array_equal(back, f) for f in flows):
        print("mixed content after kill", k)
        sys.exit(1)
print("ok")
"""


def test_sigkill_mid_write_leaves_old_or_new(tmp_path):
    """Issue 10: SIGKILL mid-write left a partial file. A forked writer
    rewrites an 8 MB .flo in a loop, alternating two contents, and is killed
    at 20 points of the loop; each time the destination is one complete
    version. (A hidden temporary file may be left beside it: documented.)"""
    path = tmp_path / "big.flo"
    done = subprocess.run([sys.executable, "-c", _KILL_CHILD, str(path)], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stdout + done.stderr
    for p in tmp_path.iterdir():
        assert p.name == "big.flo" or (p.name.startswith(".big.flo.") and
                                       p.name.endswith(".tmp")), p.name


# --- issue 10 leftover: experiments.py and bench/run.py write through atomic_write ---
def test_experiments_outputs_keep_old_file_on_failure(tmp_path):
    """experiments.write_outputs used open(path, "w"): a payload that fails
    to serialise half-way truncated the old JSON. Now the old file stays."""
    from types import SimpleNamespace

    from flowmotion import experiments

    out = tmp_path / "exp.json"
    out.write_text("old")
    bad = {"rows": [], "x": list(range(1000)) + [object()]}  # json fails after some output
    with pytest.raises(TypeError):
        experiments.write_outputs(SimpleNamespace(json=str(out), csv=None), bad)
    assert out.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["exp.json"]
    experiments.write_outputs(SimpleNamespace(json=str(out), csv=str(tmp_path / "e.csv")),
                              {"rows": [{"a": 1, "T": [0.0, 0.0, 1.0]}]})
    assert '"rows"' in out.read_text()
    assert (tmp_path / "e.csv").read_text().splitlines() == ["a,T_x,T_y,T_z", "1,0.0,0.0,1.0"]


def test_save_figure_atomic_and_by_extension(tmp_path):
    pytest.importorskip("matplotlib")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from flowmotion.viz import save_figure

    fig = Figure(figsize=(2, 2))
    FigureCanvasAgg(fig)
    fig.subplots().plot([0, 1], [1, 0])
    for name, magic in (("a.png", b"\x89PNG"), ("a.jpg", b"\xff\xd8\xff"), ("a.pdf", b"%PDF"),
                        ("a", b"\x89PNG")):
        save_figure(fig, tmp_path / name)
        assert (tmp_path / name).read_bytes().startswith(magic), name
    old = tmp_path / "old.png"
    old.write_bytes(b"old")
    with pytest.raises(ValueError, match="cannot write a figure as 'xyz'"):
        save_figure(fig, tmp_path / "old.xyz")
    fig.savefig = lambda f, **kw: (f.write(b"partial"), 1 / 0)
    with pytest.raises(ZeroDivisionError):
        save_figure(fig, old)
    assert old.read_bytes() == b"old"
    assert not list(tmp_path.glob(".*.tmp"))


def test_no_direct_writes_in_experiments_and_bench():
    """Source check: every output of experiments.py and bench/run.py goes
    through atomic_write / save_figure (reading with open() is fine)."""
    import re

    root = pathlib.Path(__file__).resolve().parents[2]
    for rel in ("python/flowmotion/experiments.py", "bench/run.py"):
        text = (root / rel).read_text()
        assert not re.search(r"\bopen\([^)]*['\"][wax]b?['\"]", text), rel
        assert not re.search(r"\.savefig\(", text), rel
