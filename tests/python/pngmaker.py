"""Hand-assembled PNG files for the tests of flowmotion.io: the reader is
checked on bytes it did not write (PNG specification, ISO/IEC 15948,
sections 5, 7-9, 11.2.2).  Filter types 0 (None) and 1 (Sub) only: enough
to know every sample's expected value; libpng's own filters are exercised
through imagecodecs.png_encode in the round trips."""
import struct
import zlib

import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
CTYPE = {1: 0, 2: 4, 3: 2, 4: 6}  # samples per pixel -> colour type
ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
         (0, 1, 1, 2))


def chunk(kind, payload, bad_crc=False):
    crc = zlib.crc32(kind + payload) ^ (1 if bad_crc else 0)
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)


def ihdr(width, height, depth, ctype, interlace=0):
    return chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, ctype, 0, 0, interlace))


def scanlines(img, filter_type=0):
    """Filtered rows (filter byte + bytes) of a uint8/uint16 image, big-endian samples."""
    img = np.asarray(img)
    raw = np.ascontiguousarray(img.astype(">u2") if img.dtype == np.uint16 else img)
    rows = raw.view(np.uint8).reshape(img.shape[0], -1)
    bpp = (img.shape[2] if img.ndim == 3 else 1) * img.dtype.itemsize
    if filter_type == 1:  # Sub: each byte minus the byte bpp to its left
        left = np.zeros_like(rows)
        left[:, bpp:] = rows[:, :-bpp]
        rows = (rows.astype(np.int16) - left) & 0xFF
    body = np.empty((rows.shape[0], rows.shape[1] + 1), np.uint8)
    body[:, 0] = filter_type
    body[:, 1:] = rows
    return body.tobytes()


def image_data(img, interlace=0, filter_type=0):
    """The uncompressed image data of ``img``: one image, or the seven
    Adam7 pass images one after the other (empty passes omitted)."""
    if not interlace:
        return scanlines(img, filter_type)
    out = b""
    for x0, y0, dx, dy in ADAM7:
        sub = np.asarray(img)[y0::dy, x0::dx]
        if sub.shape[0] and sub.shape[1]:
            out += scanlines(sub, filter_type)
    return out


def png(img, interlace=0, filter_type=0, before=b"", after=b"", idat_pieces=1,
        body=None, depth=None, ctype=None, size=None):
    """A complete PNG of ``img`` (uint8/uint16, 1-4 samples); ``before`` /
    ``after`` are extra chunks around the IDAT chunks; ``body`` replaces the
    uncompressed image data; ``depth``, ``ctype``, ``size`` override IHDR."""
    img = np.asarray(img)
    samples = img.shape[2] if img.ndim == 3 else 1
    height, width = size[::-1] if size else img.shape[:2]
    depth = depth or (16 if img.dtype == np.uint16 else 8)
    ctype = CTYPE[samples] if ctype is None else ctype
    data = zlib.compress(image_data(img, interlace, filter_type) if body is None else body)
    step = -(-len(data) // idat_pieces)
    idat = b"".join(chunk(b"IDAT", data[i:i + step]) for i in range(0, len(data), step))
    return (SIGNATURE + ihdr(width, height, depth, ctype, interlace) + before + idat + after
            + chunk(b"IEND", b""))
