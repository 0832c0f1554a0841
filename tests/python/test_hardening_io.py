"""Regression tests for what tests/fuzz/fuzz_io.py found in flowmotion.io
(issue 7), and the bounds of the readers (issue 10, section 5). Each input
once raised something other than FormatError, or read without limit; the
readers must name the file and the problem instead, before allocating what
a header claims. The fuzzer's own crash inputs are in
tests/fuzz/regressions/io/ and are replayed by test_fuzz_regression_inputs."""
import os
import pathlib
import struct
import subprocess
import sys
import textwrap
import tracemalloc
import zlib

import numpy as np
import pytest

from flowmotion import io as fio

REGRESSIONS = pathlib.Path(__file__).resolve().parents[1] / "fuzz" / "regressions" / "io"
READERS = ["read_flo", "read_pnm", "read_png", "read_kitti_flow", "read_flow", "read_image",
           "read_gray", "read_mask"]


def chunk(kind, payload):
    return (struct.pack(">I", len(payload)) + kind + payload
            + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF))


def png(width, height, depth, ctype, body):
    ihdr = struct.pack(">IIBBBBB", width, height, depth, ctype, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(body))
            + chunk(b"IEND", b""))


def test_png_side_beyond_the_specification(tmp_path):
    """IHDR 0xffffffff x 0xffffff16 overflowed zlib's max_length argument
    (OverflowError) in the built-in 16-bit decoder."""
    p = tmp_path / "huge.png"
    p.write_bytes(png(0xFFFFFFFF, 0xFFFFFF16, 16, 4, b"\0" * 16))
    for reader in (fio.read_png, fio.read_kitti_flow, fio.read_image, fio.read_gray):
        with pytest.raises(fio.FormatError, match="width 4294967295"):
            reader(p)


def test_png_header_larger_than_its_data(tmp_path):
    """A header of 10000 x 10000 16-bit RGB pixels (within the pixel limit)
    over a few bytes of data is refused before anything of that size is
    allocated."""
    p = tmp_path / "liar.png"
    p.write_bytes(png(10000, 10000, 16, 2, b"\0" * 64))
    with pytest.raises(fio.FormatError, match="cannot hold the 10000 x 10000 pixels"):
        fio.read_kitti_flow(p)
    p.write_bytes(png(10000, 10000, 8, 0, b"\0" * 64))
    with pytest.raises(fio.FormatError, match="cannot hold"):
        fio.read_png(p)


def _peak_mib(fn):
    """Peak of Python and numpy allocations (tracemalloc) while fn runs."""
    tracemalloc.start()
    try:
        fn()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return peak / 2 ** 20


def _bomb(tmp_path, side, depth=16, extra_rows=0, missing_rows=0):
    """A grey PNG of side x side zeros whose image data really holds
    side + extra_rows - missing_rows rows: ~777 kB for 20000 x 20000 x 16 bit."""
    rows = side + extra_rows - missing_rows
    block = b"\0" * ((1 + side * depth // 8) * 100)  # 100 rows
    # raw deflate, reset after each block so that every block compresses to
    # the same bytes: the stream is one block's bytes repeated, then a zlib
    # header and the Adler-32 of the whole (RFC 1950) around it
    z = zlib.compressobj(9, zlib.DEFLATED, -15)
    z.compress(block)
    z.flush(zlib.Z_FULL_FLUSH)
    piece = z.compress(block) + z.flush(zlib.Z_FULL_FLUSH)
    adler = 1
    for _ in range(rows // 100):
        adler = zlib.adler32(block, adler)
    assert rows % 100 == 0
    body = (b"\x78\xda" + piece * (rows // 100) + z.flush()
            + struct.pack(">I", adler & 0xFFFFFFFF))
    p = tmp_path / "bomb.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side,
                  depth, 0, 0, 0, 0)) + chunk(b"IDAT", body) + chunk(b"IEND", b""))
    return p


def test_png_bomb_beyond_the_pixel_limit_allocates_nothing(tmp_path):
    """Issue 10: a 777 kB 16-bit PNG declaring 20000 x 20000 took 2.3-4.3 GB
    before the size check. The pixel limit (2^28) refuses it from the header:
    the reader's allocations stay below 2 MiB."""
    p = _bomb(tmp_path, 20000)
    assert p.stat().st_size < 900_000
    for reader in (fio.read_png, fio.read_image, fio.read_gray, fio.read_mask,
                   fio.read_flow, fio.image_size):
        def read():
            with pytest.raises(fio.SizeLimitError, match="20000 x 20000 = 400000000 pixels"):
                reader(p)
        assert _peak_mib(read) < 2


def test_png_inflation_is_capped(tmp_path, monkeypatch):
    """With the limit raised, image data that inflates to more (or less) than
    the header's size is refused while inflating in 1 MiB pieces: nothing
    of the image's size (here 152 MiB) is allocated."""
    monkeypatch.setattr(fio, "MAX_PIXELS", 10 ** 9)
    assert fio.read_png(_bomb(tmp_path, 400, 16)).shape == (400, 400)  # the maker is right
    for extra, missing, words in ((100, 0, "too long"), (0, 100, "truncated")):
        p = _bomb(tmp_path, 8000, 16, extra, missing)
        def read():
            with pytest.raises(fio.FormatError, match=words):
                fio.read_png(p)
        assert _peak_mib(read) < 8


def test_pixel_limit_is_configurable(tmp_path, monkeypatch, rng):
    """MAX_PIXELS, else FLOWMOTION_MAX_PIXELS, else 2^28; every format."""
    flow = rng.standard_normal((10, 20, 2)).astype(np.float32)
    fio.write_flo(tmp_path / "f.flo", flow)
    fio.write_pnm(tmp_path / "i.pgm", np.zeros((10, 20), np.uint8))
    fio.write_png(tmp_path / "i.png", np.zeros((10, 20), np.uint16))
    readers = [(fio.read_flo, "f.flo"), (fio.read_pnm, "i.pgm"), (fio.read_png, "i.png"),
               (fio.read_gray, "i.png"), (fio.image_size, "i.pgm")]
    assert fio.max_pixels() == 2 ** 28
    monkeypatch.setenv("FLOWMOTION_MAX_PIXELS", "199")
    for reader, name in readers:
        with pytest.raises(fio.SizeLimitError, match="20 x 10 = 200 pixels, more than the "
                                                     "limit of 199"):
            reader(tmp_path / name)
    monkeypatch.setenv("FLOWMOTION_MAX_PIXELS", "200")
    np.testing.assert_array_equal(fio.read_flo(tmp_path / "f.flo"), flow)
    monkeypatch.setattr(fio, "MAX_PIXELS", 150)        # the attribute wins
    with pytest.raises(fio.SizeLimitError, match="limit of 150"):
        fio.read_png(tmp_path / "i.png")
    monkeypatch.setattr(fio, "MAX_PIXELS", None)
    for bad in ("lots", "-3", "0"):
        monkeypatch.setenv("FLOWMOTION_MAX_PIXELS", bad)
        with pytest.raises(ValueError, match="FLOWMOTION_MAX_PIXELS must be a positive"):
            fio.read_flo(tmp_path / "f.flo")
    monkeypatch.delenv("FLOWMOTION_MAX_PIXELS")
    monkeypatch.setattr(fio, "MAX_PIXELS", 2.5)
    with pytest.raises(ValueError, match="MAX_PIXELS must be a positive integer"):
        fio.max_pixels()


def test_png_file_longer_than_its_image_can_need(tmp_path):
    """A tiny image followed by a huge ancillary chunk: refused from the
    file size, before the file is read."""
    p = tmp_path / "long.png"
    p.write_bytes(png(2, 2, 8, 0, b"\0\0\0" * 2))
    with open(p, "r+b") as f:
        f.truncate(70 << 20)  # a sparse 70 MiB file
    def read():
        with pytest.raises(fio.FormatError, match="more than a 2x2 PNG can need"):
            fio.read_png(p)
    assert _peak_mib(read) < 2


READERS_ALL = READERS + ["image_size"]


@pytest.mark.parametrize("reader", READERS_ALL)
def test_devices_are_refused_before_reading(reader):
    """Issue 10: read_image('/dev/zero') read without limit (12 GB RSS in
    20 s). Only regular files are read."""
    with pytest.raises(fio.FormatError, match="character device, not a regular file"):
        getattr(fio, reader)("/dev/zero")


def test_fifo_and_folder_are_refused_without_blocking(tmp_path):
    """A FIFO with no writer would block open(); it is refused at once (in a
    subprocess with a timeout, so that a regression hangs nothing)."""
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    code = textwrap.dedent(f"""
        from flowmotion import io as fio
        for reader in {READERS_ALL!r}:
            try:
                getattr(fio, reader)({str(fifo)!r})
            except fio.FormatError as exc:
                assert "FIFO" in str(exc), exc
            else:
                raise SystemExit("read a FIFO")
        for reader in {READERS_ALL!r}:
            try:
                getattr(fio, reader)({str(tmp_path)!r})
            except IsADirectoryError as exc:
                assert exc.filename == {str(tmp_path)!r}
            else:
                raise SystemExit("read a folder")
        print("ok")
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_pnm_header_is_bounded(tmp_path):
    """A header of endless comments is refused after 64 KiB."""
    p = tmp_path / "comments.pgm"
    p.write_bytes(b"P5\n" + b"# a comment\n" * 7000 + b"4 3 255\n" + bytes(12))
    with pytest.raises(fio.FormatError, match="longer than 65536 bytes"):
        fio.read_pnm(p)
    with pytest.raises(fio.FormatError, match="longer than 65536 bytes"):
        fio.image_size(p)
    p.write_bytes(b"P5\n" + b"# a comment\n" * 5000 + b"4 3 255\n" + bytes(12))
    assert fio.read_pnm(p).shape == (3, 4) and fio.image_size(p) == (4, 3)


def test_pnm_reads_only_what_the_header_says(tmp_path):
    """The samples the header announces are read, not the rest of the file
    (a second image, or a huge tail)."""
    p = tmp_path / "tail.pgm"
    p.write_bytes(b"P5 4 3 255\n" + bytes(range(12)))
    with open(p, "r+b") as f:
        f.truncate(200 << 20)  # 200 MiB, sparse
    assert _peak_mib(lambda: fio.read_pnm(p)) < 2
    assert fio.read_pnm(p).tolist() == [list(range(r * 4, r * 4 + 4)) for r in range(3)]


def test_pnm_header_number_with_thousands_of_digits(tmp_path):
    """int() refuses more than 4300 digits with a plain ValueError that
    named neither the file nor the field."""
    p = tmp_path / "digits.pgm"
    p.write_bytes(b"P5 " + b"1" * 5000 + b" 1 255\n\0")
    with pytest.raises(fio.FormatError, match="width has 5000 digits"):
        fio.read_pnm(p)
    with pytest.raises(fio.FormatError, match="digits"):
        fio.read_gray(p)


def _assemble(blob):
    """fuzz_io.py's mode 2: 13 IHDR bytes + scanlines -> a PNG."""
    ihdr, body = blob[:13].ljust(13, b"\0"), blob[13:]
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(body))
            + chunk(b"IEND", b""))


@pytest.mark.parametrize("name", sorted(p.name for p in REGRESSIONS.glob("*"))
                         if REGRESSIONS.is_dir() else [])
def test_fuzz_regression_inputs(tmp_path, name):
    """Every saved fuzzer input: the reader it selects raises FormatError
    or MissingDependencyError, or returns an array."""
    data = (REGRESSIONS / name).read_bytes()
    reader = getattr(fio, READERS[data[0] % len(READERS)])
    blob = data[1:]
    if (data[0] >> 3) % 4 == 2:
        blob = _assemble(blob)
    p = tmp_path / "input"
    p.write_bytes(blob)
    try:
        out = reader(p)
    except (fio.FormatError, fio.MissingDependencyError):
        return
    assert isinstance(out, np.ndarray)


def test_npy_header_that_numpy_cannot_tokenize(tmp_path):
    """Issue 13, found by tests/fuzz/fuzz_io.py: a .npy header whose text
    ends inside an open bracket made numpy.lib.format raise
    tokenize.TokenError ("EOF in multi-line statement") out of read_flow."""
    header = b"{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3, 2\n"
    header = header.ljust(118, b" ") + b"\n"
    p = tmp_path / "bad.npy"
    p.write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + bytes(48))
    with pytest.raises(fio.FormatError, match="bad.npy: corrupt .npy header"):
        fio.read_flow(p)
    deep = b"{'descr': '<f4', 'fortran_order': False, 'shape': " + b"(" * 3000 + b"}"
    deep = deep.ljust(3990, b" ") + b"\n"
    p.write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(deep)) + deep)
    with pytest.raises(fio.FormatError, match="corrupt .npy header"):
        fio.read_flow(p)


def test_npz_member_at_a_negative_offset(tmp_path):
    """Issue 13, found by tests/fuzz/fuzz_io.py: an end record giving the
    central directory 1000 bytes further than it is puts the members at
    negative offsets; zipfile seeks there and OSError(EINVAL) escaped
    read_flow."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        z.writestr("flow.npy", bytes(100))
    data = bytearray(buf.getvalue())
    end = data.rindex(b"PK\x05\x06")
    offset = struct.unpack_from("<I", data, end + 16)[0]
    struct.pack_into("<I", data, end + 16, offset + 1000)   # the central directory's offset
    p = tmp_path / "neg.npz"
    p.write_bytes(bytes(data))
    with pytest.raises(fio.FormatError, match=r"neg.npz: corrupt .npz \(member 'flow'\): "
                                              r"\[Errno 22\] Invalid argument"):
        fio.read_flow(p)
