"""Reading and writing flow fields, images and masks.

Formats
-------
* Middlebury ``.flo`` (Baker et al., "A Database and Evaluation Methodology
  for Optical Flow", flowIO.cpp): the float32 tag 202021.25 (the bytes
  ``PIEH``), int32 width, int32 height, then height x width interleaved
  (u, v) float32, little-endian, row-major.  Components with ``|value| >
  1e9`` mark an unknown flow vector.
* Binary PGM (``P5``) and PPM (``P6``) of netpbm, maxval 1..65535 (one byte
  per sample up to 255, two big-endian bytes above), ``#`` comments anywhere
  in the header.
* PNG, every bit depth and colour type (8 and 16 bits, grey, grey+alpha,
  RGB, RGBA, palette, 1/2/4-bit grey, interlaced), through imagecodecs.
* KITTI flow PNG (Geiger et al., the KITTI 2012/2015 flow devkit): 16-bit
  RGB, u = (R - 2^15) / 64, v = (G - 2^15) / 64, B = 1 where the flow is
  valid and 0 elsewhere.
* NumPy ``.npy`` and ``.npz`` holding an (H, W, 2) array of real numbers
  (u, v last), read header first with numpy.lib.format and never through
  pickle (object arrays are refused, as ``np.load(allow_pickle=False)``
  does); a ``.npz`` with several arrays needs ``npz_key``.
* JPEG, TIFF, BMP, WebP, GIF and JPEG 2000 through pillow (the header is
  read and the pixel limit checked before any pixel is decoded; pillow's
  own ``PIL.Image.MAX_IMAGE_PIXELS`` check also applies to these).  TIFF
  with more than 8 bits per colour sample is decoded by libtiff through
  imagecodecs, since pillow reduces 16-bit RGB to 8 bits.
* Camera calibration files (OpenCV YAML/JSON, KITTI, COLMAP, ROS, Kalibr):
  :func:`read_calibration`, in :mod:`flowmotion.calib`.

Why imagecodecs for PNG
-----------------------
PNG is decoded and encoded by libpng through the required dependency
imagecodecs (``imagecodecs.png_decode`` / ``png_encode``), which keeps 16-bit
colour.  pillow (checked: 11.3, 12.0, 13.0) reads 16-bit RGB or RGBA as 8-bit,
which would ruin KITTI flow (1/64 px steps in 16 bits); pyspng only
decodes; imageio reads PNG through pillow.  libpng is not left alone with a
hostile file, though: every PNG first goes through :func:`_png_scan` and
:func:`_png_inflate_check` here, in linear time and bounded memory:

* every chunk's CRC is checked with ``zlib.crc32``, because libpng only
  warns about (and drops) an ancillary chunk with a bad CRC, and imagecodecs
  stops reading after the image data, so a damaged ``tEXt`` chunk or
  ``IEND`` would load silently (pillow's ``Image.verify()`` would mean
  decoding with a second library);
* the header's width x height is checked against :func:`max_pixels` and
  against what the compressed data can hold, before anything is allocated;
* the image data is inflated once in 1 MiB pieces that are counted and
  dropped, and must come to exactly the size the header implies: inflation
  is capped at that size, and too much or too little data is an error
  rather than a libpng warning.

Bounds
------
Readers open only regular files (a device such as ``/dev/zero``, a FIFO or a
socket is refused before a byte is read), read only what the header says
the file holds, and refuse images of more than :func:`max_pixels` pixels
(2^28 by default) with :class:`SizeLimitError`.  ``MAX_PIXELS`` sets the
limit: ``None`` (the default) means the environment variable
``FLOWMOTION_MAX_PIXELS`` if set, else 2^28; assign an int to override
both.  A PNG file may be at most its raw pixel data plus 1/16 plus 64 MiB
long; a PGM/PPM header at most 64 KiB.

Unknown / invalid flow
----------------------
The readers return flow as float32 (H, W, 2) in the library's convention
(u right, v down, pixels per frame) with **both components NaN** wherever
the file marks the vector unknown (``.flo``: either component above 1e9 in
magnitude or not finite; KITTI: B == 0).  The estimators already treat NaN
as invalid, so a field read here can be passed on unchanged;
:func:`flow_valid` gives the validity mask.  The writers store NaN, Inf and
``|value| > 1e9`` (or pixels where ``valid`` is False) as the format's
unknown marker (1e10 in ``.flo``, B = 0 in KITTI).

Writers
-------
Every writer goes through :func:`atomic_write`: the data goes to a
temporary file in the destination's folder, is flushed and fsynced, and
then replaces the destination in one ``os.replace``; the folder is fsynced
after.  A failure at any point (a full disk, a bad array, an interrupt)
removes the temporary file and leaves the old file as it was, and the error
names the destination.  A process killed outright (SIGKILL, power loss)
leaves the destination old or complete, and at worst a hidden
``.NAME.XXXXXXXX.tmp`` beside it.  (Linux's unnamed ``O_TMPFILE`` files
would leave nothing, but linking them into place through ``/proc`` fails
in some sandboxes, this one included.)

Errors
------
A file that exists but is not what it claims (bad tag or magic number, size
disagreeing with the header, truncated data, bad header fields, bad PNG
checksum, not a regular file) raises :class:`FormatError`, a ``ValueError``
whose message names the file and the problem.  A missing file raises the
usual ``FileNotFoundError`` and a folder ``IsADirectoryError``.  Every
function takes ``str`` or ``pathlib.Path``.
"""
from __future__ import annotations

import contextlib
import errno
import io as _stdio
import os
import secrets
import stat
import struct
import warnings
import zlib

import numpy as np

__all__ = [
    "FormatError", "SizeLimitError", "MissingDependencyError", "FLO_TAG", "UNKNOWN_FLOW",
    "MAX_PIXELS", "DEFAULT_MAX_PIXELS", "max_pixels", "flow_valid", "atomic_write",
    "read_flo", "write_flo", "read_kitti_flow", "write_kitti_flow", "read_flow", "write_flow",
    "read_pnm", "write_pnm", "read_png", "write_png", "read_image", "write_image",
    "image_size", "read_gray", "read_mask", "read_npy_flow", "read_npz_flow", "npz_keys",
    "write_npy_flow", "FLOW_SUFFIXES", "read_calibration",
]

FLO_TAG = 202021.25          # b"PIEH" read as a little-endian float32
UNKNOWN_FLOW = 1e10          # what flowIO.cpp writes for an unknown vector
UNKNOWN_THRESHOLD = 1e9      # |value| above this is unknown (flowIO.cpp, and the C library)
DEFAULT_MAX_PIXELS = 2 ** 28  # 16384 x 16384: a 2 GiB flow field in float32
MAX_PIXELS = None            # None: FLOWMOTION_MAX_PIXELS if set, else DEFAULT_MAX_PIXELS
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNM_HEADER_MAX = 65536      # bytes of a PGM/PPM header (comments included)
_INFLATE_PIECE = 1 << 20     # bytes inflated at a time when checking PNG image data


class FormatError(ValueError):
    """A file is corrupt, truncated, or not in the format it should be.
    ``path`` is the file and ``problem`` the reason; ``str()`` gives both."""

    def __init__(self, path, problem):
        self.path = os.fspath(path) if path is not None else None
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class SizeLimitError(FormatError):
    """A file's header declares more pixels than :func:`max_pixels` allows."""


class MissingDependencyError(ImportError):
    """A package that this operation needs is not installed."""


def _require(module, package, purpose):
    """Import ``module`` lazily or explain which package to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{purpose} needs the package '{package}', which is not installed "
            f"(pip install {package})", name=module) from exc


def _fspath(path):
    try:
        return os.fspath(path)
    except TypeError:
        raise TypeError(f"path must be a str or os.PathLike, got {path!r}") from None


def max_pixels() -> int:
    """The largest width x height a reader accepts: ``MAX_PIXELS`` if it is
    set, else the environment variable ``FLOWMOTION_MAX_PIXELS``, else
    2^28.  A bad value raises ``ValueError`` naming where it came from."""
    if MAX_PIXELS is not None:
        value, origin = MAX_PIXELS, "flowmotion.io.MAX_PIXELS"
    else:
        text = os.environ.get("FLOWMOTION_MAX_PIXELS", "").strip()
        if not text:
            return DEFAULT_MAX_PIXELS
        origin = "the environment variable FLOWMOTION_MAX_PIXELS"
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{origin} must be a positive integer (a number of pixels), "
                             f"got {text!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{origin} must be a positive integer (a number of pixels), got "
                         f"{value!r}")
    return int(value)


def _check_pixels(path, width, height, what):
    limit = max_pixels()
    if width * height > limit:
        raise SizeLimitError(path, f"the {what} header declares {width} x {height} = "
                                   f"{width * height} pixels, more than the limit of {limit} "
                                   f"(flowmotion.io.MAX_PIXELS or FLOWMOTION_MAX_PIXELS)")


# ---------------------------------------------------------------------------
# bounded reading
# ---------------------------------------------------------------------------
def _file_kind(mode):
    for test, name in ((stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"),
                       (stat.S_ISFIFO, "FIFO (named pipe)"), (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


def _open_regular(path):
    """Open ``path`` for reading if it is a regular file; return (binary
    file, size in bytes).  Opened with O_NONBLOCK so that a FIFO without a
    writer does not block the open; devices, FIFOs and sockets are refused,
    since they can be read without end (``/dev/zero``)."""
    name = _fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(name, flags)
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), name)
        if not stat.S_ISREG(st.st_mode):
            raise FormatError(path, f"is a {_file_kind(st.st_mode)}, not a regular file "
                                    f"(refused: it could be read without end)")
        f = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    return f, st.st_size


def _read_into(f, array, path):
    """Fill ``array`` (contiguous) from ``f``; a short read means the file
    shrank after its size was checked."""
    view = memoryview(array).cast("B")
    got = 0
    while got < len(view):
        n = f.readinto(view[got:])
        if not n:
            raise FormatError(path, f"truncated: the file ended after {got} of the "
                                    f"{len(view)} bytes of data (did it change while "
                                    f"being read?)")
        got += n


def _read_exact(f, n, path):
    data = f.read(n)
    if len(data) != n:
        raise FormatError(path, f"truncated: the file ended after {len(data)} of {n} bytes "
                                f"(did it change while being read?)")
    return data


# ---------------------------------------------------------------------------
# atomic writing
# ---------------------------------------------------------------------------
def _renamed_error(exc, name, tmp):
    """The OSError ``exc`` naming the destination ``name`` instead of the
    temporary file (or nothing); errors about other files pass unchanged."""
    if exc.filename not in (None, tmp):
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), name)


def _fsync_folder(folder, name):
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return  # a folder one may write into but not open: nothing to sync with
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF, errno.EROFS):
            raise OSError(exc.errno, f"{exc.strerror} (syncing the folder after replacing "
                                     f"the file)", name) from None
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", encoding: str | None = None,
                 newline: str | None = None):
    """Context manager: a file object whose content replaces ``path`` only
    when the ``with`` block ends without an error.

    ``mode`` is ``"wb"`` (binary) or ``"w"`` (text; ``encoding`` default
    UTF-8, ``newline`` as for ``open``).  Writes go to a temporary file
    ``.NAME.XXXXXXXX.tmp`` in the destination's folder (so that the rename
    stays on one file system), which is flushed, fsynced, given the old
    file's permissions (and owner, where allowed), and moved over ``path``
    by ``os.replace``; then the folder is fsynced.  On any error, or an
    interrupt, the temporary file is removed, the old file is left as it
    was, and an ``OSError`` names ``path``.  A symbolic link is written
    through (its target is replaced).  A destination that exists but is
    not a regular file (``/dev/null``, ``/dev/stdout``, a FIFO) is written
    directly: there is nothing there to destroy, and renaming over a device
    would replace the device.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_write: mode must be 'wb' or 'w', got {mode!r}")
    name = _fspath(path)
    try:
        st = os.stat(name)
    except FileNotFoundError:
        st = None  # a new file (or a dangling link: created at its target below)
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), name)
    text_args = {"encoding": encoding or "utf-8", "newline": newline} if mode == "w" else {}
    if st is not None and not stat.S_ISREG(st.st_mode):
        with open(name, mode, **text_args) as f:
            yield f
        return
    dest = os.path.realpath(name) if os.path.islink(name) else name
    folder = os.path.dirname(os.path.abspath(dest))
    base = os.path.basename(dest)[:200]  # the temporary name stays below NAME_MAX
    tmp = fd = None
    for _ in range(100):
        tmp = os.path.join(folder, f".{base}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL
                         | getattr(os, "O_CLOEXEC", 0), 0o666)
            break
        except FileExistsError:
            continue
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, name) from None
    else:
        raise FileExistsError(errno.EEXIST, "no free temporary file name", name)
    done = False
    try:
        with os.fdopen(fd, "wb") as raw:
            out = _stdio.TextIOWrapper(raw, **text_args) if mode == "w" else raw
            yield out
            out.flush()
            os.fsync(raw.fileno())
            if mode == "w":
                out.detach()
        if st is not None:
            os.chmod(tmp, stat.S_IMODE(st.st_mode))
            if hasattr(os, "chown") and (st.st_uid, st.st_gid) != (os.getuid(), os.getgid()):
                with contextlib.suppress(OSError):  # allowed to root (or the same group)
                    os.chown(tmp, st.st_uid, st.st_gid)
        os.replace(tmp, dest)
        done = True
    except OSError as exc:
        raise _renamed_error(exc, name, tmp) from None
    finally:
        if not done:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    _fsync_folder(folder, name)


def _write_bytes(path, *parts):
    with atomic_write(path) as f:
        for part in parts:
            f.write(part)


# ---------------------------------------------------------------------------
# validity
# ---------------------------------------------------------------------------
def flow_valid(flow) -> np.ndarray:
    """(H, W) bool: True where both components are finite and at most 1e9 in
    magnitude (the library's definition of a valid flow vector)."""
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (height, width, 2), got {flow.shape}")
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(flow) & (np.abs(flow) <= UNKNOWN_THRESHOLD)
    return ok.all(axis=2)


def _check_flow_array(flow, valid):
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ValueError(f"flow must have shape (height, width, 2), got {flow.shape}")
    if flow.dtype.kind not in "fiu":
        raise TypeError(f"flow must be a real numeric array, got dtype {flow.dtype}")
    if flow.shape[0] < 1 or flow.shape[1] < 1:
        raise ValueError(f"flow must have at least one pixel, got shape {flow.shape}")
    ok = flow_valid(flow)
    if valid is not None:
        valid = np.asarray(valid)
        if valid.shape != flow.shape[:2]:
            raise ValueError(f"valid must have shape {flow.shape[:2]}, got {valid.shape}")
        if valid.dtype.kind not in "biu":
            raise TypeError(f"valid must be a boolean or integer array, got {valid.dtype}")
        ok &= valid != 0
    return flow, ok


# ---------------------------------------------------------------------------
# Middlebury .flo
# ---------------------------------------------------------------------------
def _flo_header(head, path, size):
    """(byte order, width, height) of a .flo file of ``size`` bytes whose
    first bytes are ``head``; checks the tag, the sizes and the file size."""
    if len(head) < 12:
        raise FormatError(path, f"file is {len(head)} bytes, too short for the 12-byte "
                                f".flo header (truncated or not a .flo file)")
    endian = "<"
    tag = struct.unpack("<f", head[:4])[0]
    if tag != FLO_TAG:
        if struct.unpack(">f", head[:4])[0] == FLO_TAG:
            endian = ">"
        else:
            raise FormatError(path, f"bad .flo tag {head[:4]!r} (float {tag!r}); expected "
                                    f"{FLO_TAG} (b'PIEH'): not a Middlebury .flo file")
    width, height = struct.unpack(endian + "ii", head[4:12])
    if width < 1 or height < 1:
        raise FormatError(path, f"bad .flo header: width {width}, height {height} "
                                f"(both must be positive)")
    expected = 12 + 8 * width * height
    if size != expected:
        what = "truncated" if size < expected else "has trailing bytes"
        raise FormatError(path, f"size mismatch: a {width}x{height} .flo file is {expected} "
                                f"bytes, this one is {size} ({what})")
    _check_pixels(path, width, height, ".flo")
    return endian, width, height


def read_flo(path) -> np.ndarray:
    """Read a Middlebury ``.flo`` file: float32 (H, W, 2), NaN where unknown.

    Checks the tag, that width and height are positive, that the file holds
    exactly 12 + 8 * width * height bytes, and the pixel limit, before the
    data is read.  A byte-swapped (big-endian) file, as written by
    flowIO.cpp on a big-endian machine, is recognised by its tag and read
    correctly."""
    f, size = _open_regular(path)
    with f:
        endian, width, height = _flo_header(f.read(12), path, size)
        flow = np.empty((height, width, 2), dtype=endian + "f4")
        _read_into(f, flow, path)
    flow = flow.astype(np.float32, copy=False)  # native byte order
    flow[~flow_valid(flow)] = np.nan
    return flow


def write_flo(path, flow, valid=None) -> None:
    """Write (H, W, 2) flow as a little-endian Middlebury ``.flo`` file
    (atomically: see :func:`atomic_write`).  Invalid vectors (NaN, Inf,
    |value| > 1e9, or ``valid`` False) are stored as the unknown marker
    1e10 in both components."""
    flow, ok = _check_flow_array(flow, valid)
    out = np.array(flow, dtype="<f4", order="C")  # a copy: the marker is written into it
    out[~ok] = UNKNOWN_FLOW
    height, width = out.shape[:2]
    _write_bytes(path, struct.pack("<fii", FLO_TAG, width, height), memoryview(out).cast("B"))


# ---------------------------------------------------------------------------
# binary PGM / PPM
# ---------------------------------------------------------------------------
_WHITESPACE = b" \t\r\n\x0b\x0c"


def _pnm_header(data, path, complete=True):
    """Parse 'P5|P6 <width> <height> <maxval>' with comments; return
    (magic, width, height, maxval, offset of the first sample).  ``data``
    is the start of the file, all of it when ``complete``; otherwise
    running past its end means a header longer than _PNM_HEADER_MAX."""
    if len(data) < 2 or data[:1] != b"P" or data[1:2] not in b"1234567":
        raise FormatError(path, f"not a PGM/PPM file: starts with {data[:8]!r}, "
                                f"expected the magic number P5 or P6")
    magic = data[:2].decode()
    if magic not in ("P5", "P6"):
        kind = {"P1": "ASCII PBM", "P2": "ASCII PGM", "P3": "ASCII PPM", "P4": "binary PBM",
                "P7": "PAM"}[magic]
        raise FormatError(path, f"is a {kind} file ({magic}); only binary PGM (P5) and PPM "
                                f"(P6) are supported")
    pos, n = 2, len(data)

    def ended(what):
        if not complete:
            return FormatError(path, f"bad {magic} header: longer than {_PNM_HEADER_MAX} "
                                     f"bytes before the {what}")
        return None

    fields = []
    for name in ("width", "height", "maxval"):
        while pos < n:  # whitespace and comments before the field
            c = data[pos:pos + 1]
            if c in _WHITESPACE:
                pos += 1
            elif c == b"#":
                while pos < n and data[pos:pos + 1] not in (b"\n", b"\r"):
                    pos += 1
            else:
                break
        if pos >= n:
            raise ended(name) or FormatError(path, f"bad {magic} header: file ends before "
                                                   f"the {name} (truncated)")
        start = pos
        while pos < n and 48 <= data[pos] <= 57:
            pos += 1
        if pos >= n and ended(name):
            raise ended(name)
        if pos == start or (pos < n and data[pos:pos + 1] not in _WHITESPACE
                            and data[pos:pos + 1] != b"#"):
            found = data[start:start + 12]
            raise FormatError(path, f"bad {magic} header: expected the {name} as a decimal "
                                    f"number, found {found!r}")
        if pos - start > 18:  # int() refuses > 4300 digits with a plain ValueError (issue 7)
            raise FormatError(path, f"bad {magic} header: the {name} has {pos - start} digits")
        fields.append(int(data[start:pos]))
    width, height, maxval = fields
    if width < 1 or height < 1:
        raise FormatError(path, f"bad {magic} header: width {width}, height {height} (both "
                                f"must be positive)")
    if not 1 <= maxval <= 65535:
        raise FormatError(path, f"bad {magic} header: maxval {maxval} outside 1..65535")
    # exactly one whitespace character separates maxval from the samples; a
    # comment there ends with the newline that then plays that part (as in netpbm)
    if data[pos:pos + 1] == b"#":
        while pos < n and data[pos:pos + 1] not in (b"\n", b"\r"):
            pos += 1
    if pos >= n:
        raise ended("pixel data") or FormatError(path, f"{magic} file ends after the header: "
                                                       f"no pixel data (truncated)")
    return magic, width, height, maxval, pos + 1


def _pnm_open_header(f, size, path):
    head = f.read(min(size, _PNM_HEADER_MAX))
    return _pnm_header(head, path, complete=len(head) >= size)


def _pnm_read(f, size, path):
    """Decode the (first) image of an open PGM/PPM file of ``size`` bytes."""
    magic, width, height, maxval, offset = _pnm_open_header(f, size, path)
    channels = 1 if magic == "P5" else 3
    sample = 1 if maxval < 256 else 2
    nbytes = width * height * channels * sample
    available = size - offset
    if available < nbytes:
        raise FormatError(path, f"truncated {magic} data: the header says {width}x{height}, "
                                f"maxval {maxval} ({nbytes} bytes of samples) but only "
                                f"{available} bytes follow")
    _check_pixels(path, width, height, magic)
    # bytes past the image are allowed (netpbm files may hold several images); the first is read
    img = np.empty((height, width) if channels == 1 else (height, width, 3),
                   dtype=np.uint8 if sample == 1 else np.dtype(">u2"))
    f.seek(offset)
    _read_into(f, img, path)
    img = img.astype(np.uint8 if sample == 1 else np.uint16, copy=False)
    if maxval not in (255, 65535):
        top = int(img.max())
        if top > maxval:
            raise FormatError(path, f"corrupt {magic} data: sample value {top} exceeds "
                                    f"maxval {maxval}")
    return img, maxval


def read_pnm(path, return_maxval: bool = False):
    """Read a binary PGM (P5) or PPM (P6) image: (H, W) or (H, W, 3), uint8
    when maxval < 256 else uint16, samples as stored (not rescaled).  With
    ``return_maxval`` returns (image, maxval).  The header (at most 64 KiB)
    is checked, then exactly the samples it announces are read."""
    f, size = _open_regular(path)
    with f:
        img, maxval = _pnm_read(f, size, path)
    return (img, maxval) if return_maxval else img


def _integer_image(image, maxval, what):
    """Check an image array for writing; return (uint8|uint16 array, maxval)."""
    img = np.asarray(image)
    if img.dtype == np.bool_:
        img = img.astype(np.uint8) * np.uint8(255)
    elif img.dtype.kind not in "iu":
        raise TypeError(f"{what} needs an integer (uint8/uint16) or boolean image, got dtype "
                        f"{img.dtype}; convert first, e.g. np.clip(a * 255, 0, 255)."
                        f"astype(np.uint8)")
    if img.size == 0:
        raise ValueError(f"{what}: the image is empty (shape {img.shape})")
    lo, hi = int(img.min()), int(img.max())
    if lo < 0 or hi > 65535:
        raise ValueError(f"{what}: sample values must be in 0..65535, got {lo}..{hi}")
    if maxval is None:  # 8-bit data (uint8, or small values of a wider type) -> 255
        maxval = 65535 if (img.dtype == np.uint16 or hi > 255) else 255
    maxval = int(maxval)
    if not 1 <= maxval <= 65535:
        raise ValueError(f"{what}: maxval must be in 1..65535, got {maxval}")
    if hi > maxval:
        raise ValueError(f"{what}: sample value {hi} exceeds maxval {maxval}")
    return img.astype(np.uint8 if maxval < 256 else np.uint16), maxval


def write_pnm(path, image, maxval=None) -> None:
    """Write (H, W) as binary PGM (P5) or (H, W, 3) as binary PPM (P6),
    atomically (:func:`atomic_write`).  ``image``: uint8, uint16, other
    integers in 0..65535, or bool (written 0 / 255).  ``maxval`` defaults
    to 255 for 8-bit data and 65535 for 16-bit."""
    img, maxval = _integer_image(image, maxval, "write_pnm")
    if img.ndim == 2:
        magic = b"P5"
    elif img.ndim == 3 and img.shape[2] == 3:
        magic = b"P6"
    else:
        raise ValueError(f"write_pnm needs shape (H, W) for PGM or (H, W, 3) for PPM, got "
                         f"{img.shape}")
    body = np.ascontiguousarray(img, dtype=">u2" if maxval >= 256 else np.uint8)
    _write_bytes(path, b"%s\n%d %d\n%d\n" % (magic, img.shape[1], img.shape[0], maxval),
                 memoryview(body).cast("B"))


# ---------------------------------------------------------------------------
# PNG: checked here (PNG specification, ISO/IEC 15948, sections 5, 7, 8,
# 11.2.2), decoded and encoded by libpng through imagecodecs
# ---------------------------------------------------------------------------
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_PNG_SAMPLES = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per stored pixel
_PNG_MAX_SIDE = 2 ** 31 - 1
_DEFLATE_MAX_RATIO = 1032  # deflate's largest expansion: a 258-byte match per 2 bits
# Adam7 passes (spec 8.2): first column, first row, column step, row step
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
          (0, 1, 1, 2))


class _InterlaceNotice:
    """Logging filter: drop libpng's "Interlace handling should be turned on
    when using png_read_image", which imagecodecs logs for every interlaced
    file although libpng then de-interlaces correctly (tested); any other
    libpng warning still reaches the "imagecodecs" logger."""

    @staticmethod
    def filter(record):
        return "Interlace handling should be turned on" not in record.getMessage()


def _png_codec():
    """imagecodecs' (png_decode, png_encode, PngError)."""
    try:
        from imagecodecs import PngError, png_decode, png_encode
    except ImportError as exc:
        raise MissingDependencyError(
            "reading or writing PNG needs the package 'imagecodecs' (libpng), a dependency "
            "of flowmotion that is not installed (pip install imagecodecs)",
            name="imagecodecs") from exc
    import logging

    logger = logging.getLogger("imagecodecs")
    if _InterlaceNotice not in logger.filters:
        logger.addFilter(_InterlaceNotice)
    return png_decode, png_encode, PngError


def _png_ihdr(data, path):
    """(width, height, bit depth, colour type, interlace) from the IHDR
    chunk, which must come first; its CRC, sizes and field values are
    checked (spec 11.2.2)."""
    if not data.startswith(_PNG_SIGNATURE):
        raise FormatError(path, f"not a PNG file: starts with {data[:8]!r}")
    if len(data) < 33 or data[8:16] != b"\0\0\0\x0dIHDR":
        raise FormatError(path, "corrupt or truncated PNG: no IHDR chunk first")
    if zlib.crc32(data[12:29]) != struct.unpack(">I", data[29:33])[0]:
        raise FormatError(path, "corrupt PNG: CRC mismatch in chunk 'IHDR'")
    width, height, depth, ctype, comp, filt, interlace = struct.unpack(">IIBBBBB", data[16:29])
    if width < 1 or height < 1 or width > _PNG_MAX_SIDE or height > _PNG_MAX_SIDE:
        # found by tests/fuzz/fuzz_io.py (issue 7): larger sizes overflowed zlib's length
        raise FormatError(path, f"bad PNG header: width {width}, height {height} (each must "
                                f"be in 1..{_PNG_MAX_SIDE})")
    if depth not in _PNG_DEPTHS.get(ctype, ()):
        raise FormatError(path, f"bad PNG header: bit depth {depth} with colour type {ctype} "
                                f"(allowed: " + "; ".join(
                                    f"type {t}: {', '.join(map(str, d))}"
                                    for t, d in _PNG_DEPTHS.items()) + ")")
    if comp != 0 or filt != 0 or interlace not in (0, 1):
        raise FormatError(path, f"bad PNG header: compression {comp}, filter method {filt}, "
                                f"interlace {interlace}")
    return width, height, depth, ctype, interlace


def _png_raw_size(width, height, bits, interlace):
    """Bytes of the filtered scanlines that the image data inflates to: per
    row a filter byte and the packed samples, over the one image or the
    seven Adam7 pass images (spec 7.2, 8.2)."""
    if not interlace:
        return height * (1 + (width * bits + 7) // 8)
    total = 0
    for x0, y0, dx, dy in _ADAM7:
        w = (width - x0 + dx - 1) // dx
        h = (height - y0 + dy - 1) // dy
        if w > 0 and h > 0:
            total += h * (1 + (w * bits + 7) // 8)
    return total


def _png_scan(data, path):
    """Walk the chunks up to IEND, checking every length and CRC (spec 5.3);
    return the IDAT payloads as memoryviews."""
    view = memoryview(data)
    pos, n = len(_PNG_SIGNATURE), len(data)
    idat = []
    while True:
        if pos + 8 > n:
            raise FormatError(path, "truncated PNG: the file ends before the IEND chunk")
        length, kind = struct.unpack_from(">I4s", data, pos)
        name = kind.decode("latin-1")
        if length > _PNG_MAX_SIDE:
            raise FormatError(path, f"corrupt PNG: chunk {name!r} claims {length} bytes "
                                    f"(at most 2^31 - 1)")
        end = pos + 12 + length
        if end > n:
            raise FormatError(path, f"truncated PNG: chunk {name!r} of {length} bytes runs "
                                    f"past the end of the file")
        if zlib.crc32(view[pos + 4:end - 4]) != struct.unpack_from(">I", data, end - 4)[0]:
            raise FormatError(path, f"corrupt PNG: CRC mismatch in chunk {name!r}")
        if kind == b"IDAT":
            idat.append(view[pos + 8:end - 4])
        elif kind == b"IEND":
            return idat
        pos = end


def _png_inflate_check(idat, expected, path, width, height):
    """Inflate the image data in pieces of at most 1 MiB, counting and
    dropping them, and check that it is one complete zlib stream of exactly
    ``expected`` bytes (the cap: inflation stops past it)."""
    compressed = sum(len(p) for p in idat)
    if expected > _DEFLATE_MAX_RATIO * compressed + 64:
        # added after tests/fuzz/fuzz_io.py found header-only sizes (issue 7)
        raise FormatError(path, f"truncated or corrupt PNG: {compressed} bytes of compressed "
                                f"image data cannot hold the {width} x {height} pixels "
                                f"({expected} bytes) of its header")
    d = zlib.decompressobj()
    total = 0
    data = b"".join(idat)
    try:
        while True:
            piece = d.decompress(data, _INFLATE_PIECE)
            total += len(piece)
            if total > expected:
                raise FormatError(path, f"corrupt PNG: the image data inflates to more than "
                                        f"the {expected} bytes of a {width}x{height} image "
                                        f"(too long)")
            data = d.unconsumed_tail
            if d.eof or (not data and len(piece) < _INFLATE_PIECE):
                break
    except zlib.error as exc:
        raise FormatError(path, f"corrupt PNG image data: {exc}") from None
    if total < expected or not d.eof:
        raise FormatError(path, f"PNG image data is {total} bytes after decompression"
                                f"{'' if d.eof else ' (the compressed stream is cut short)'}, "
                                f"expected {expected} for {width}x{height} (truncated)")
    if d.unused_data:
        raise FormatError(path, f"corrupt PNG: {len(d.unused_data)} bytes after the end of "
                                f"the compressed image data")


def _png_load(path, check=None):
    """Read, check and decode a PNG file: (array, bit depth).  ``check``
    (width, height, depth, colour type) may refuse the header first."""
    f, size = _open_regular(path)
    with f:
        head = f.read(33)
        width, height, depth, ctype, interlace = _png_ihdr(head, path)
        _check_pixels(path, width, height, "PNG")
        if check is not None:
            check(width, height, depth, ctype)
        expected = _png_raw_size(width, height, depth * _PNG_SAMPLES[ctype], interlace)
        limit = expected + expected // 16 + (64 << 20)
        if size > limit:
            raise FormatError(path, f"file is {size} bytes, more than a {width}x{height} PNG "
                                    f"can need ({limit}): refused")
        f.seek(0)
        data = _read_exact(f, size, path)
    idat = _png_scan(data, path)
    _png_inflate_check(idat, expected, path, width, height)
    del idat
    png_decode, _, PngError = _png_codec()
    try:
        img = png_decode(data)
    except MemoryError:
        raise MemoryError(f"{_fspath(path)}: not enough memory to decode the {width}x{height} "
                          f"PNG") from None
    except (PngError, ValueError, RuntimeError) as exc:
        raise FormatError(path, f"corrupt PNG: {exc}") from None
    if img.dtype not in (np.uint8, np.uint16) or img.shape[:2] != (height, width):
        raise FormatError(path, f"unsupported PNG: decoded as {img.dtype} {img.shape}")
    return img, depth


def read_png(path) -> np.ndarray:
    """Read a PNG image: (H, W) grey, (H, W, 2) grey+alpha, (H, W, 3) RGB or
    (H, W, 4) RGBA; uint16 for 16-bit files, else uint8 (1/2/4-bit grey
    scaled to 0..255, palette expanded to RGB).  A ``tRNS`` transparency
    chunk becomes an alpha channel.  Checks every CRC, the pixel limit and
    the size of the image data before decoding (see the module's notes)."""
    return _png_load(path)[0]


def _check_png_image(image, what):
    img = np.asarray(image)
    if img.dtype == np.bool_:
        img = img.astype(np.uint8) * np.uint8(255)
    if img.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"{what} needs a uint8, uint16 or boolean image, got dtype "
                        f"{img.dtype}")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 2, 3, 4))):
        raise ValueError(f"{what} needs shape (H, W) or (H, W, C) with C in 1..4, got "
                         f"{img.shape}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"{what}: the image is empty (shape {img.shape})")
    if img.shape[0] > _PNG_MAX_SIDE or img.shape[1] > _PNG_MAX_SIDE:
        raise ValueError(f"{what}: PNG allows at most {_PNG_MAX_SIDE} pixels a side, got "
                         f"shape {img.shape}")
    return np.ascontiguousarray(img)


def _png_bytes(img):
    _, png_encode, _ = _png_codec()
    return png_encode(img)


def write_png(path, image) -> None:
    """Write a uint8/uint16/bool image of shape (H, W), (H, W, 2), (H, W, 3)
    or (H, W, 4) as an 8- or 16-bit PNG (grey, grey+alpha, RGB, RGBA),
    atomically (:func:`atomic_write`); bool is written as 0 / 255."""
    img = _check_png_image(image, "write_png")
    _write_bytes(path, _png_bytes(img))


# ---------------------------------------------------------------------------
# KITTI flow PNG
# ---------------------------------------------------------------------------
def _kitti_header(path):
    def check(width, height, depth, ctype):
        if depth != 16 or ctype not in (2, 6):
            raise FormatError(path, f"not a KITTI flow PNG: expected 16-bit RGB, got bit "
                                    f"depth {depth}, colour type {ctype}")
    return check


def read_kitti_flow(path) -> np.ndarray:
    """Read a KITTI flow PNG: float32 (H, W, 2) with u = (R - 2^15) / 64,
    v = (G - 2^15) / 64, NaN where B == 0 (not valid)."""
    img, _ = _png_load(path, _kitti_header(path))
    flow = (img[:, :, :2].astype(np.float32) - 32768.0) / 64.0
    flow[img[:, :, 2] == 0] = np.nan
    return flow


def write_kitti_flow(path, flow, valid=None) -> None:
    """Write (H, W, 2) flow as a KITTI 16-bit RGB PNG (R = u * 64 + 2^15,
    G = v * 64 + 2^15, rounded, B = 1 where valid), atomically.  Invalid
    vectors (NaN, Inf, |value| > 1e9, or ``valid`` False) are written as
    (0, 0, 0), as the devkit does.  The format holds |u|, |v| up to 512 px
    in steps of 1/64; larger values are clipped (with a warning), as the
    devkit does."""
    flow, ok = _check_flow_array(flow, valid)
    img = np.zeros(flow.shape[:2] + (3,), dtype=np.uint16)
    scaled = np.where(ok[:, :, None], flow.astype(np.float64), 0.0) * 64.0 + 32768.0
    scaled = np.rint(scaled)
    if ((scaled < 0) | (scaled > 65535))[ok].any():
        warnings.warn(f"{_fspath(path)}: flow beyond the KITTI range (about +-512 px) was "
                      f"clipped", RuntimeWarning, stacklevel=2)
    img[:, :, :2] = np.clip(scaled, 0, 65535).astype(np.uint16)
    img[:, :, 2] = ok
    img[~ok] = 0
    _write_bytes(path, _png_bytes(_check_png_image(img, "write_kitti_flow")))


# ---------------------------------------------------------------------------
# other image formats: pillow (JPEG, TIFF, BMP, WebP, GIF, JPEG 2000), and
# libtiff through imagecodecs for TIFF with more than 8 bits of colour
# ---------------------------------------------------------------------------
_PIL_FORMATS = ("JPEG", "TIFF", "BMP", "WEBP", "GIF", "JPEG2000")
_PIL_MODES_8 = {"L": None, "LA": None, "RGB": None, "RGBA": None, "1": "L", "P": "palette",
                "PA": "RGBA", "RGBX": "RGB", "RGBa": "RGBA", "La": "LA", "CMYK": "RGB",
                "YCbCr": "RGB"}
_PIL_MODES_16 = ("I;16", "I;16L", "I;16B", "I;16N")
_TIFF_EXTRA = 64 << 20  # bytes a TIFF may hold beyond its raw samples (metadata, thumbnails)


def _pillow():
    try:
        from PIL import Image
    except ImportError as exc:
        raise MissingDependencyError(
            "reading JPEG, TIFF, BMP, WebP, GIF or JPEG 2000 images needs the package "
            "'pillow', a dependency of flowmotion that is not installed (pip install pillow)",
            name="PIL") from exc
    return Image


def _pil_error(path, exc, what):
    """A FormatError for what pillow (or a codec under it) raised on a bad
    file; an OSError with an errno (the disk, not the data) passes on."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return exc
    text = str(exc).strip() or type(exc).__name__
    return FormatError(path, f"corrupt or unsupported {what}: {text}")


# what pillow and its codecs raise on bad data (pillow's own docs: OSError,
# SyntaxError, ValueError; its plugins also let struct, EOF and index errors out)
_PIL_ERRORS = (OSError, SyntaxError, ValueError, TypeError, EOFError, IndexError, KeyError,
               ZeroDivisionError, struct.error)


def _format_by_magic(head):
    """The format a file's first bytes announce (for messages only)."""
    for magic, name in ((b"\xff\xd8", "JPEG"), (b"II*\0", "TIFF"), (b"MM\0*", "TIFF"),
                        (b"BM", "BMP"), (b"GIF8", "GIF"), (b"\0\0\0\x0cjP  ", "JPEG 2000"),
                        (b"\xff\x4f\xff\x51", "JPEG 2000")):
        if head.startswith(magic):
            return name
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "WebP"
    return "image"


def _pil_open(f, path, head):
    """Open (header only, no pixels decoded) an image in one of
    _PIL_FORMATS; the pixel limit is checked here, before any decoding."""
    Image = _pillow()
    Image.init()  # registers every plugin (formats= names only registered ones)
    try:
        im = Image.open(f, formats=_PIL_FORMATS)
    except Image.DecompressionBombError as exc:
        raise SizeLimitError(path, f"{exc} (pillow's PIL.Image.MAX_IMAGE_PIXELS, which also "
                                   f"applies to the formats read through pillow)") from None
    except Image.UnidentifiedImageError:
        raise FormatError(path, f"not an image in a supported format: starts with {head[:8]!r}; "
                                f"expected PNG, PGM/PPM, JPEG, TIFF, BMP, WebP, GIF or JPEG "
                                f"2000") from None
    except MemoryError:
        raise
    except _PIL_ERRORS as exc:
        raise _pil_error(path, exc, f"{_format_by_magic(head)} header") from None
    width, height = im.size
    if width < 1 or height < 1:
        raise FormatError(path, f"bad {im.format} header: width {width}, height {height}")
    _check_pixels(path, width, height, im.format)
    return im


def _tiff_deep_colour(im):
    """True for a TIFF with colour samples of more than 8 bits, which
    pillow (checked: 11.3 to 13.0) reduces to 8 bits."""
    if im.format != "TIFF":
        return False
    tags = getattr(im, "tag_v2", {})
    bits = tags.get(258, (8,))
    bits = bits if isinstance(bits, tuple) else (bits,)
    return max(bits) > 8 and int(tags.get(277, 1)) >= 3


def _tiff_decode(f, size, path, width, height, bits, samples):
    """Decode the first page of a deep-colour TIFF with libtiff
    (imagecodecs.tiff_decode): uint16 (H, W, C)."""
    limit = width * height * samples * ((bits + 7) // 8) * 2 + _TIFF_EXTRA
    if size > limit:
        raise FormatError(path, f"file is {size} bytes, more than a {width}x{height} TIFF can "
                                f"need ({limit}): refused")
    f.seek(0)
    data = _read_exact(f, size, path)
    try:
        from imagecodecs import tiff_decode
    except ImportError as exc:
        raise MissingDependencyError(
            "reading TIFF with 16-bit colour needs the package 'imagecodecs' (libtiff), a "
            "dependency of flowmotion that is not installed (pip install imagecodecs)",
            name="imagecodecs") from exc
    try:
        img = tiff_decode(data, index=0)
    except MemoryError:
        raise MemoryError(f"{_fspath(path)}: not enough memory to decode the {width}x{height} "
                          f"TIFF") from None
    except Exception as exc:  # imagecodecs.TiffError and what libtiff's wrapper raises
        raise FormatError(path, f"corrupt or unsupported TIFF: {exc}") from None
    if img.shape[:2] != (height, width) or img.dtype not in (np.uint8, np.uint16):
        raise FormatError(path, f"unsupported TIFF: decoded as {img.dtype} {img.shape}, the "
                                f"header says {width}x{height}")
    return img


def _pil_read(f, size, path, head):
    """(image, maxval) of a file in one of _PIL_FORMATS: the first page or
    frame, samples as stored (no EXIF rotation, no colour management)."""
    im = _pil_open(f, path, head)
    width, height = im.size
    what = f"{im.format} image"
    if _tiff_deep_colour(im):
        tags = im.tag_v2
        bits = tags.get(258)
        bits = max(bits if isinstance(bits, tuple) else (bits,))
        img = _tiff_decode(f, size, path, width, height, bits, int(tags.get(277)))
        return img, (65535 if img.dtype == np.uint16 else 255)
    mode = im.mode
    try:
        if mode in _PIL_MODES_16:
            img = np.asarray(im).astype(np.uint16)  # native byte order
            maxval = 65535
        elif mode in _PIL_MODES_8:
            target = _PIL_MODES_8[mode]
            if target == "palette":
                target = "RGBA" if "transparency" in im.info else "RGB"
            if target is not None:
                im = im.convert(target)
            img = np.asarray(im)
            maxval = 255
        else:
            raise FormatError(path, f"unsupported {what}: pillow mode {mode!r} (32-bit "
                                    f"integer or floating-point samples, or an unusual colour "
                                    f"space); expected 8- or 16-bit grey or colour")
    except (FormatError, MemoryError):
        raise
    except _PIL_ERRORS as exc:
        raise _pil_error(path, exc, what) from None
    if img.dtype == np.bool_:
        img = img.astype(np.uint8) * np.uint8(255)
    if img.shape[:2] != (height, width) or img.dtype not in (np.uint8, np.uint16):
        raise FormatError(path, f"unsupported {what}: decoded as {img.dtype} {img.shape}")
    return np.ascontiguousarray(img), maxval


# ---------------------------------------------------------------------------
# NumPy .npy / .npz flow (numpy's own header reader; never pickle)
# ---------------------------------------------------------------------------
_NPY_MAGIC = b"\x93NUMPY"
_ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")


def _npy_header(fp, path, where):
    """(shape, fortran_order, dtype) from a .npy header, read by
    numpy.lib.format (versions 1.0 and 2.0, headers up to 10,000 bytes)."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fp)
        if version == (1, 0):
            return fmt.read_array_header_1_0(fp)
        if version == (2, 0):
            return fmt.read_array_header_2_0(fp)
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - numpy parses the header text with tokenize
        # and ast.literal_eval, which raise TokenError, SyntaxError, ValueError, ... on bad
        # text (tests/fuzz/fuzz_io.py found tokenize.TokenError, issue 13); the header is
        # at most 10,000 bytes, so nothing here is large
        if isinstance(exc, OSError) and exc.errno is not None:
            raise
        raise FormatError(path, f"corrupt .npy header{where}: "
                                f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
    raise FormatError(path, f"unsupported .npy version {version[0]}.{version[1]}{where} "
                            f"(expected 1.0 or 2.0)")


def _npy_flow(fp, path, data_bytes, where=""):
    """Read one .npy stream holding (H, W, 2) real numbers: the header is
    checked (no Python objects, shape, pixel limit, size) before the data
    is read.  ``data_bytes`` is the stream's length after the header is
    read, given as a function of the header's end offset."""
    shape, fortran, dtype = _npy_header(fp, path, where)
    if dtype.hasobject:
        raise FormatError(path, f"the array{where} holds Python objects (dtype {dtype}), "
                                f"which only pickle can read: refused (allow_pickle=False)")
    if dtype.fields is not None or dtype.kind not in "fiu":
        raise FormatError(path, f"the array{where} has dtype {dtype}; expected real numbers "
                                f"(float or integer)")
    if len(shape) != 3 or shape[2] != 2:
        hint = ""
        if len(shape) == 3 and shape[0] == 2:
            hint = " (this looks like (2, H, W), u and v first: transpose it to (H, W, 2))"
        raise FormatError(path, f"the array{where} has shape {tuple(shape)}; expected (H, W, "
                                f"2) flow with u, v last{hint}")
    height, width = int(shape[0]), int(shape[1])
    if height < 1 or width < 1:
        raise FormatError(path, f"the array{where} is empty: shape {tuple(shape)}")
    _check_pixels(path, width, height, ".npy")
    nbytes = height * width * 2 * dtype.itemsize
    available = data_bytes(fp)
    if available != nbytes:
        what = "truncated" if available < nbytes else "has trailing bytes"
        raise FormatError(path, f"size mismatch{where}: a {tuple(shape)} {dtype} array is "
                                f"{nbytes} bytes of data, the file holds {available} ({what})")
    arr = np.empty((2, width, height) if fortran else (height, width, 2), dtype=dtype)
    _read_into(fp, arr, path)
    if fortran:
        arr = arr.transpose(2, 1, 0)
    flow = arr.astype(np.float32)
    flow[~flow_valid(flow)] = np.nan
    return flow


def read_npy_flow(path) -> np.ndarray:
    """Read flow from a ``.npy`` file holding an (H, W, 2) array of real
    numbers (u, v last): float32, NaN where a component is NaN, infinite or
    above 1e9 in magnitude.  Object arrays (pickle) are refused."""
    f, size = _open_regular(path)
    with f:
        return _npy_flow(f, path, lambda fp: size - fp.tell())


def _zip_error(path, exc, what):
    """A FormatError for what zipfile (or zlib, bz2, lzma under it) raised
    on a corrupt archive.  An OSError with an errno is the disk's, not the
    data's, and passes on, except EINVAL: zipfile seeks to the offsets the
    archive gives, and a negative one is EINVAL (found by fuzz_io, issue 13)."""
    if isinstance(exc, OSError) and exc.errno not in (None, errno.EINVAL):
        return exc
    text = " ".join(str(exc).split()) or type(exc).__name__
    return FormatError(path, f"corrupt .npz ({what}): {text}")


def _open_zip(f, path):
    import zipfile

    try:
        return zipfile.ZipFile(f)
    except MemoryError:
        raise
    except Exception as exc:  # noqa: BLE001 - BadZipFile, ValueError, OSError(EINVAL), ...
        raise _zip_error(path, exc, "zip file") from None


def npz_keys(path) -> list:
    """The names of the arrays in a ``.npz`` file (its ``NAME.npy`` members)."""
    f, _ = _open_regular(path)
    with f, _open_zip(f, path) as z:
        return [i.filename[:-4] for i in z.infolist() if i.filename.endswith(".npy")]


def read_npz_flow(path, key=None) -> np.ndarray:
    """Read flow from a ``.npz`` file: the array ``key``, or its only array
    when ``key`` is None (several arrays and no key is an error listing
    them).  Read as :func:`read_npy_flow` reads a ``.npy``, from the zip
    member as a stream (compressed or not): at most the header's size is
    inflated, and the member's CRC is checked."""
    f, _ = _open_regular(path)
    with f, _open_zip(f, path) as z:
        members = {i.filename[:-4]: i for i in z.infolist() if i.filename.endswith(".npy")}
        if key is None:
            if len(members) != 1:
                listed = ", ".join(sorted(members)) or "none"
                raise FormatError(path, f"holds {len(members)} arrays ({listed}); choose one "
                                        f"with npz_key= (the command line's --npz-key)")
            key = next(iter(members))
        elif key not in members:
            raise FormatError(path, f"has no array {key!r}; it holds "
                                    f"{', '.join(sorted(members)) or 'none'}")
        info = members[key]
        where = f" {key!r}"
        try:
            with z.open(info) as member:
                flow = _npy_flow(member, path, lambda fp: info.file_size - fp.tell(), where)
                if member.read(1):
                    raise FormatError(path, f"the array{where} has trailing bytes")
        except (FormatError, MemoryError):
            raise
        except Exception as exc:  # noqa: BLE001 - BadZipFile (CRC), zlib/bz2/lzma errors,
            # NotImplementedError (compression), RuntimeError (encrypted), OSError(EINVAL)
            raise _zip_error(path, exc, f"member{where}") from None
    return flow


def write_npy_flow(path, flow, valid=None) -> None:
    """Write (H, W, 2) flow as a float32 ``.npy`` file, atomically; invalid
    vectors (NaN, Inf, |value| > 1e9, or ``valid`` False) as NaN."""
    flow, ok = _check_flow_array(flow, valid)
    out = np.array(flow, dtype=np.float32)
    out[~ok] = np.nan
    with atomic_write(path) as f:
        np.save(f, out, allow_pickle=False)


# ---------------------------------------------------------------------------
# dispatch by content
# ---------------------------------------------------------------------------
def _head(path, n=8):
    f, _ = _open_regular(path)
    with f:
        return f.read(n)


FLOW_SUFFIXES = (".flo", ".png", ".npy", ".npz")


def read_flow(path, npz_key=None) -> np.ndarray:
    """Read a flow field, recognised by its first bytes (not its name):
    Middlebury ``.flo``, KITTI flow PNG, ``.npy`` or ``.npz`` holding an
    (H, W, 2) array (``npz_key`` picks one of several arrays in a ``.npz``).
    float32 (H, W, 2), NaN marks unknown vectors."""
    head = _head(path)
    if head.startswith(_PNG_SIGNATURE):
        return read_kitti_flow(path)
    if len(head) >= 4 and (head[:4] == b"PIEH" or head[:4] == b"HEIP"):
        return read_flo(path)
    if head.startswith(_NPY_MAGIC):
        return read_npy_flow(path)
    if head[:4] in _ZIP_MAGICS:
        return read_npz_flow(path, npz_key)
    name = _fspath(path).lower()
    if name.endswith(".flo"):
        return read_flo(path)  # gives the precise error (bad tag, too short)
    if name.endswith(".npy"):
        return read_npy_flow(path)
    raise FormatError(path, f"not a flow file: starts with {head!r}; expected a Middlebury "
                            f".flo (tag PIEH), a KITTI flow PNG, or a NumPy .npy / .npz "
                            f"holding an (H, W, 2) array")


def write_flow(path, flow, valid=None) -> None:
    """Write flow as KITTI PNG for a name ending in ``.png``, ``.npy`` for
    ``.npy``, else ``.flo``."""
    name = _fspath(path).lower()
    if name.endswith(".png"):
        write_kitti_flow(path, flow, valid)
    elif name.endswith(".npy"):
        write_npy_flow(path, flow, valid)
    else:
        write_flo(path, flow, valid)


def _is_pnm(head):
    return head[:1] == b"P" and head[1:2] in (b"1", b"2", b"3", b"4", b"5", b"6", b"7")


def _read_image_maxval(path):
    f, size = _open_regular(path)
    with f:
        head = f.read(16)
        f.seek(0)
        if _is_pnm(head):
            return _pnm_read(f, size, path)
        if not head.startswith(_PNG_SIGNATURE):
            return _pil_read(f, size, path, head)
    img, depth = _png_load(path)
    return img, (65535 if depth == 16 else 255)


def image_size(path) -> tuple:
    """(width, height) of an image from its header alone (checked as the
    readers check it, the pixel limit included), without decoding the
    pixels: PGM, PPM, PNG, and the formats read through pillow."""
    f, size = _open_regular(path)
    with f:
        head = f.read(min(size, _PNM_HEADER_MAX))
        if not (head.startswith(_PNG_SIGNATURE) or _is_pnm(head)):
            f.seek(0)
            return _pil_open(f, path, head[:16]).size
    if head.startswith(_PNG_SIGNATURE):
        width, height = _png_ihdr(head, path)[:2]
        what = "PNG"
    else:
        magic, width, height = _pnm_header(head, path, complete=len(head) >= size)[:3]
        what = magic
    _check_pixels(path, width, height, what)
    return width, height


def read_image(path) -> np.ndarray:
    """Read an image, recognised by its content, as uint8 or uint16 samples
    as stored: (H, W) grey, (H, W, 2) grey + alpha, (H, W, 3) RGB or (H, W,
    4) RGBA.  PGM/PPM (our reader), PNG (libpng through imagecodecs), JPEG,
    TIFF, BMP, WebP, GIF and JPEG 2000 (pillow; TIFF with 16-bit colour
    through libtiff in imagecodecs, since pillow reduces it to 8 bits).  The
    first page or frame of a multi-page file; palette images expanded to
    RGB(A); CMYK and YCbCr converted to RGB by pillow; EXIF orientation and
    ICC profiles are not applied (the pixels as stored, as a calibration of
    the sensor expects)."""
    return _read_image_maxval(path)[0]


def write_image(path, image, maxval=None) -> None:
    """Write PNG for names ending in ``.png``, else PGM/PPM (see write_pnm)."""
    if _fspath(path).lower().endswith(".png"):
        if maxval is not None:
            raise ValueError("maxval applies to PGM/PPM only")
        write_png(path, image)
    else:
        write_pnm(path, image, maxval)


def read_gray(path, scale: float = 255.0) -> np.ndarray:
    """Read an image (any format of :func:`read_image`) as float32 grey
    (H, W) with ``maxval`` (255 for 8-bit samples, 65535 for 16-bit) mapped
    to ``scale`` (default: the 0..255 range of 8-bit images, whatever the
    file's bit depth).  Colour becomes grey by the ITU-R BT.601 luma
    weights on the stored (gamma-encoded) values, 0.299 R + 0.587 G +
    0.114 B; an alpha channel is ignored."""
    img, maxval = _read_image_maxval(path)
    g = img.astype(np.float32)
    if g.ndim == 3:
        if g.shape[2] in (1, 2):
            g = g[:, :, 0]
        else:
            g = 0.299 * g[:, :, 0] + 0.587 * g[:, :, 1] + 0.114 * g[:, :, 2]
    return (g * np.float32(scale / maxval)).astype(np.float32)


def read_mask(path) -> np.ndarray:
    """Read a mask image (any format of :func:`read_image`) as (H, W) bool: True (use the pixel)
    where the value is above half of maxval (colour: in any colour channel;
    alpha ignored).  A 0/255 or 0/1 (maxval 1) mask reads as expected."""
    img, maxval = _read_image_maxval(path)
    if img.ndim == 3:
        img = img[:, :, 0] if img.shape[2] in (1, 2) else img[:, :, :3].max(axis=2)
    return img.astype(np.int64) * 2 > maxval


def read_calibration(path, camera=None, rectified=True):
    """Camera intrinsics from a calibration file: see
    :func:`flowmotion.calib.read_calibration`."""
    from .calib import read_calibration as _read

    return _read(path, camera=camera, rectified=rectified)
