#!/usr/bin/env python3
"""atheris (libFuzzer for Python) harness of the file readers in
python/flowmotion/io.py (issue 7).

    python fuzz_io.py [libFuzzer options] CORPUS_DIR...   (scripts/fuzz.sh runs it)

The first input byte picks the reader (read_flo, read_pnm, read_png,
read_kitti_flow, read_flow, read_image, read_gray, read_mask: bits 0-2) and
how the rest becomes the file (bits 3-4): 0 as is; 1 as is, with every PNG
chunk's CRC recomputed (so that mutated chunks reach the decoder rather
than the checksum test); 2 a PNG assembled from 13 IHDR bytes and
uncompressed scanlines, which the harness deflates (so that mutations reach
the filters, dimensions and sizes rather than zlib); 3 as 1, with the pixel
limit io.MAX_PIXELS lowered to 64 (the SizeLimitError paths). Bit 5 set:
the reader is given a symbolic link to the file (the readers follow links;
only the kind of the final file counts). io.py is loaded from the source
tree on its own (it needs numpy and, for PNG, imagecodecs; pillow for the
other image formats), so no build of the C library is needed.

Every input also goes to io.image_size (issue 10: the header-only path of
`flowmotion frames`), which may return or raise the same two exceptions;
when the reader returned an image, image_size must give its width and
height.

A reader may return, or raise io.FormatError (the file is not what it
claims; io.SizeLimitError is one) or io.MissingDependencyError (a package
is absent). Any other exception is a finding. On success the result must
keep the module's documented promises, checked here:
  - flow: float32 (H, W, 2), H, W >= 1, u and v NaN together, no value
    above 1e9 in magnitude or infinite (unknown vectors are NaN), and
    writing it back (write_flo / write_kitti_flow) then reading gives the
    same array, NaN for NaN;
  - images: uint8 / uint16 of shape (H, W) or (H, W, C); PGM / PPM and
    PNG (8 and 16 bits) round-trip through write_pnm / write_png; other
    formats (pillow, libtiff: issue 13) only the shape and dtype;
  - read_gray: float32 (H, W), finite; read_mask: bool (H, W).
"""
import importlib.util
import os
import pathlib
import struct
import sys
import tempfile
import warnings
import zlib

import atheris

ROOT = pathlib.Path(__file__).resolve().parents[2]

# FM_IO_PY: fuzz another copy of io.py (an installed one, an older version)
_spec = importlib.util.spec_from_file_location(
    "fm_io", os.environ.get("FM_IO_PY") or ROOT / "python" / "flowmotion" / "io.py")
fio = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fio)
# coverage instrumentation of every function of io.py (loaded by path, the
# import hook of atheris.instrument_imports does not see it)
for _name, _obj in list(vars(fio).items()):
    if callable(_obj) and getattr(_obj, "__module__", None) == "fm_io" and \
            type(_obj).__name__ == "function":
        setattr(fio, _name, atheris.instrument_func(_obj))

import numpy as np  # noqa: E402

READERS = ["read_flo", "read_pnm", "read_png", "read_kitti_flow", "read_flow", "read_image",
           "read_gray", "read_mask"]
ALLOWED = (fio.FormatError, fio.MissingDependencyError)
TMP = tempfile.mkdtemp(prefix="fuzz_io_", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
PATH = os.path.join(TMP, "input")
LINK = os.path.join(TMP, "link")
BACK = os.path.join(TMP, "back")
os.symlink(PATH, LINK)
IMAGE_READERS = ("read_pnm", "read_png", "read_image", "read_gray", "read_mask")


def check_flow(flow, reread, writer):
    assert isinstance(flow, np.ndarray) and flow.dtype == np.float32, (type(flow), flow.dtype)
    assert flow.ndim == 3 and flow.shape[2] == 2 and flow.shape[0] >= 1 and flow.shape[1] >= 1
    nan = np.isnan(flow)
    assert (nan[..., 0] == nan[..., 1]).all(), "u and v must be NaN together"
    ok = flow[~nan]
    assert np.isfinite(ok).all() and (np.abs(ok) <= 1e9).all(), "an unknown value survived"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        writer(BACK, flow)
    back = reread(BACK)
    assert np.array_equal(back, flow, equal_nan=True), "write/read round trip changed the flow"


def check_image(img):
    assert isinstance(img, np.ndarray) and img.dtype in (np.uint8, np.uint16), img.dtype
    assert img.ndim == 2 or (img.ndim == 3 and 1 <= img.shape[2] <= 4), img.shape
    assert img.shape[0] >= 1 and img.shape[1] >= 1


def _chunk(kind, payload):
    return (struct.pack(">I", len(payload)) + kind + payload
            + struct.pack(">I", zlib.crc32(kind + payload) & 0xFFFFFFFF))


def fix_crcs(blob):
    """Recompute the CRC of every complete chunk of a PNG-like blob."""
    sig = b"\x89PNG\r\n\x1a\n"
    if not blob.startswith(sig):
        return blob
    out, pos = bytearray(blob[:8]), 8
    while pos + 12 <= len(blob):
        length = struct.unpack(">I", blob[pos:pos + 4])[0]
        end = pos + 12 + length
        if end > len(blob):
            break
        out += _chunk(blob[pos + 4:pos + 8], blob[pos + 8:end - 4])
        pos = end
    return bytes(out + blob[pos:])


def assemble_png(blob):
    """13 IHDR bytes, then scanlines (filter bytes included), deflated here."""
    ihdr, body = blob[:13].ljust(13, b"\0"), blob[13:]
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(body))
            + _chunk(b"IEND", b""))


def TestOneInput(data: bytes):
    if not data:
        return
    which = READERS[data[0] % len(READERS)]
    mode = (data[0] >> 3) % 4
    path = LINK if data[0] & 32 else PATH
    blob = data[1:]
    if mode in (1, 3):
        blob = fix_crcs(blob)
    elif mode == 2:
        blob = assemble_png(blob)
    with open(PATH, "wb") as f:
        f.write(blob)
    fio.MAX_PIXELS = 64 if mode == 3 else None
    try:
        size = fio.image_size(path)
    except ALLOWED:
        size = None
    try:
        out = getattr(fio, which)(path)
    except ALLOWED:
        return
    finally:
        fio.MAX_PIXELS = None
    if which in IMAGE_READERS:
        assert size == (out.shape[1], out.shape[0]), ("image_size disagrees", size, out.shape)
    if which == "read_flo":
        check_flow(out, fio.read_flo, fio.write_flo)
    elif which == "read_kitti_flow":
        check_flow(out, fio.read_kitti_flow, fio.write_kitti_flow)
    elif which == "read_flow":
        if blob[:8] == b"\x89PNG\r\n\x1a\n":
            check_flow(out, fio.read_kitti_flow, fio.write_kitti_flow)
        elif blob[:6] == b"\x93NUMPY" or blob[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
            check_flow(out, fio.read_npy_flow, fio.write_npy_flow)  # .npy / .npz (issue 13)
        else:
            check_flow(out, fio.read_flo, fio.write_flo)
    elif which == "read_pnm":
        check_image(out)
        img, maxval = fio.read_pnm(PATH, return_maxval=True)
        assert out.ndim in (2, 3) and (out.ndim == 2 or out.shape[2] == 3)
        fio.write_pnm(BACK, img, maxval)
        assert np.array_equal(fio.read_pnm(BACK), img), "PNM round trip"
    elif which in ("read_png", "read_image"):
        check_image(out)
        if blob[:8] == b"\x89PNG\r\n\x1a\n":  # 8 and 16 bits, every layout
            fio.write_png(BACK, out)
            assert np.array_equal(fio.read_png(BACK), out), "PNG round trip"
    elif which == "read_gray":
        assert out.dtype == np.float32 and out.ndim == 2, (out.dtype, out.shape)
        assert np.isfinite(out).all()
    elif which == "read_mask":
        assert out.dtype == np.bool_ and out.ndim == 2, (out.dtype, out.shape)


def main():
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
