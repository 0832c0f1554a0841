"""The ``flowmotion`` command-line tool.

    flowmotion estimate INPUT... [camera] [--method M] [--mask MASK] [--robust R]
                       [--json | --csv] [-o OUT] [--npz-key KEY] [--stop-on-error]
    flowmotion frames (VIDEO | IMAGE... | FOLDER) [camera] [--json] [-o OUT]
    flowmotion plot (FLOW [--frame IMG] | FRAME0 FRAME1) [camera] -o OUT.png
    flowmotion trajectory (VIDEO | IMAGE... | FOLDER | FLOW...) [camera] -o poses.txt
    flowmotion devices

camera: ``--calib FILE`` (OpenCV YAML/JSON, ROS, Kalibr, KITTI, COLMAP; see
flowmotion.calib) with ``--camera N`` for a file of several cameras, or
``--K fx,0,cx,0,fy,cy,0,0,1`` (9 numbers, commas or spaces), or ``--fx``
(``--fy`` defaults to fx) or ``--fov`` (horizontal, degrees, square pixels)
with ``--cx`` / ``--cy`` defaulting to the image centre ((W - 1) / 2,
(H - 1) / 2); ``--dist k1,k2,p1,p2[,k3...]`` adds lens distortion (OpenCV's
model and order) to --K, --fx or --fov.  A calibration's distortion is
used: the flow (and mask) of a distorted camera is resampled onto the
pinhole grid of the same K (flowmotion.distortion); depth, weights and the
focus of expansion are in that undistorted image.

``estimate`` inputs: flow files (.flo, KITTI PNG, .npy / .npz holding an
(H, W, 2) array), folders (every .flo, .png, .npy, .npz inside, in natural
order: frame2 before frame10) and quoted shell patterns (``'flows/*.flo'``,
expanded here, also in natural order).  One file given by name prints a
text summary (``--json``: one JSON line); anything else (several files, a
folder, a pattern, ``-o`` or ``--csv``) writes one CSV row (``--json``: one
JSON line) per file with its name.  A file that fails gives a row with its
``error`` and the others go on (``--stop-on-error`` stops at the first); the
exit status is then 1.

``frames`` inputs: one video file (MP4, MKV, AVI, ...; needs the extra
``video``, ``pip install 'flowmotion[video]'``), decoded frame by frame, or
images (PNG, PGM/PPM, JPEG, TIFF, BMP, WebP, ...), folders of images and
quoted patterns.  One row per consecutive pair, with the frames' times in
seconds (``t0``, ``t1``) for a video; a progress bar (tqdm) on a terminal.

``trajectory`` inputs: as ``frames`` (one video, or images), or flow files
(.flo, .npy, .npz; with ``--flows`` also KITTI PNG), one per consecutive
pair.  It writes the camera poses (flowmotion.sequence.trajectory) as TUM
(``timestamp tx ty tz qx qy qz qw``, .txt / .tum), CSV or JSON (by the
output's name or ``--format``; stdout: TUM), and a summary on stderr.

Exit status: 0 success; 2 bad arguments, input files (missing, corrupt,
wrong size, too large) or an output that cannot be written; 1 the
computation failed (degenerate flow, no OpenCL device, out of memory while
estimating), or for ``estimate`` with several files, any file failed.
Errors are one line on stderr naming the argument or file and what was
expected, never a traceback (set FLOWMOTION_DEBUG=1 to get the traceback).

Order of work: every argument and input is checked first (options, camera,
the headers and sizes of all input frames, the output's folder), then the
computation runs, and outputs are written last through
flowmotion.io.atomic_write: a failure or an interrupt leaves an existing
output file as it was.  ``frames -o`` and ``estimate -o`` stream their rows
into the temporary file as they are computed and replace the output when
the last one is done; interrupted (Ctrl-C, an error in a later pair, a
failed file with ``--stop-on-error``) they discard them and the old file
stays; killed outright, the old file stays and a hidden
``.NAME.XXXXXXXX.tmp`` may be left beside it.  ``--flow-dir`` is created if
missing; each flow file is written atomically as its pair is done.

Output fields: :func:`motion_record` makes the one dictionary of an
estimate that the text, CSV and JSON outputs are all made from; CSV
columns are its fields flattened (``T`` -> ``T_x, T_y, T_z``, ``camera`` ->
``camera_fx``, ...) in the order of :data:`RECORD_COLUMNS`."""
from __future__ import annotations

import argparse
import contextlib
import csv
import errno
import glob
import inspect
import json
import math
import os
import re
import sys
import warnings

import numpy as np

from . import io as fio
from ._core import METHODS, Camera, Plan, default_context, list_devices
from .errors import FlowmotionError

try:
    from ._core import ROBUST_LOSSES as _ROBUST
except ImportError:  # an older core without the table
    _ROBUST = {"cauchy": 1, "huber": 2, "tukey": 3}
ROBUST = tuple(sorted(_ROBUST))

__all__ = ["main", "motion_record", "flatten_record", "RECORD_COLUMNS"]

_PROG = "flowmotion"
_PLAN_CACHE = 4  # plans kept for flow fields of different sizes (estimate with many files)


class UsageError(Exception):
    """A bad command line or an option this build does not provide (exit 2)."""


class Failure(Exception):
    """A failure already put in words for the user: ``status`` 2 (an input
    or output) or 1 (the computation)."""

    def __init__(self, message, status):
        super().__init__(message)
        self.status = status


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line instead of usage + exit."""

    def error(self, message):
        raise UsageError(f"{message} (see '{self.prog} --help')")


# ---------------------------------------------------------------------------
# shared pieces
# ---------------------------------------------------------------------------
def _positive(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _nonnegative(text):
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _finite(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _one_of(option, values, noun):
    """argparse type: ``values`` as the only accepted strings, with an
    error naming the option, the value and every accepted one."""
    def parse(text):
        if text not in values:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}; expected one of "
                                             f"{', '.join(values)}")
        return text
    parse.__name__ = option.lstrip("-")
    return parse


def _add_camera(p):
    g = p.add_argument_group("camera (pixels; give --calib, --K, --fx or --fov)")
    g.add_argument("--calib", metavar="FILE",
                   help="calibration file: OpenCV YAML/JSON, ROS, Kalibr, KITTI "
                        "calib_cam_to_cam.txt / calib.txt, COLMAP cameras.txt")
    g.add_argument("--camera", metavar="N",
                   help="which camera of a --calib file with several (KITTI 0..3, COLMAP "
                        "CAMERA_ID, Kalibr cam1, OpenCV stereo 1 or 2)")
    g.add_argument("--unrectified", action="store_true",
                   help="KITTI calib_cam_to_cam.txt: the raw camera (K_xx, D_xx) instead of "
                        "the rectified P_rect_xx")
    g.add_argument("--K", metavar="fx,0,cx,0,fy,cy,0,0,1", dest="K",
                   help="camera matrix, 9 numbers row by row (with commas, or as 9 "
                        "arguments)")
    g.add_argument("--fx", type=_positive, help="focal length in x, pixels")
    g.add_argument("--fy", type=_positive, help="focal length in y (default: fx)")
    g.add_argument("--cx", type=_finite, help="principal point column (default: (W-1)/2)")
    g.add_argument("--cy", type=_finite, help="principal point row (default: (H-1)/2)")
    g.add_argument("--fov", type=_positive,
                   help="horizontal field of view in degrees, square pixels (instead of --fx)")
    g.add_argument("--dist", metavar="k1,k2,p1,p2[,k3...]",
                   help="lens distortion coefficients in OpenCV's order (4, 5, 8, 12 or 14 "
                        "numbers) for --K, --fx or --fov; a --calib file gives its own")


def _add_hs_options(p, title):
    """The Horn-Schunck options of the commands that compute flow from frames."""
    hs = p.add_argument_group(title)
    hs.add_argument("--alpha", type=_positive, help="smoothness weight")
    hs.add_argument("--levels", type=int, help="pyramid levels")
    hs.add_argument("--iterations", type=int, help="red-black SOR sweeps per warp (default 20)")
    hs.add_argument("--warps", type=int, help="warps per level")
    hs.add_argument("--one-way", action="store_true",
                    help="the forward flow only (default: symmetric, averaged with the "
                         "backward flow)")


def _add_estimator(p, default_method="auto"):
    g = p.add_argument_group("estimation")
    g.add_argument("--method", default=default_method, metavar="M",
                   type=_one_of("--method", METHODS, "a method"),
                   help=f"one of {', '.join(METHODS)} (default {default_method})")
    g.add_argument("--mask", metavar="MASK",
                   help="PGM or PNG mask of the flow's size: pixels above half of maxval are "
                        "used")
    g.add_argument("--robust", metavar="R", type=_one_of("--robust", ROBUST, "a robust loss"),
                   help=f"robust estimation with the loss {', '.join(ROBUST)} (every fixed "
                        f"method; auto is robust by construction: none or tukey)")
    g.add_argument("--device", help="OpenCL device index or name substring (default: "
                                    "FLOWMOTION_DEVICE, else the first CPU device)")
    g.add_argument("--spacing", type=int, help="subspace methods: grid spacing S")
    g.add_argument("--mask-size", type=int, help="subspace methods: k of the k x k mask")
    g.add_argument("--separable", action="store_true", default=None,
                   help="subspace methods: separable mask")
    g.add_argument("--sigma-n", type=_positive, help="flow noise std in pixels")
    g.add_argument("--seed", type=int, help="seed of subspace-dithered")
    g.add_argument("--max-iterations", type=int, help="iteration limit of iterative methods")
    g.add_argument("--no-pixel-check", dest="pixel_check", action="store_false", default=None,
                   help="subspace methods: skip the comparison with the pixel-level ML_2 fit "
                        "(faster; no 'inconsistent' flag)")


def _join_K(argv):
    """``--K`` followed by 9 numbers as separate arguments becomes ``--K``
    with one comma-separated argument (argparse cannot take "1 or 9")."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--dist" and i + 1 < len(argv) and argv[i + 1].startswith("-") and \
                all(_is_float(t) for t in re.split(r"[,\s]+", argv[i + 1].strip()) if t):
            # negative coefficients first (barrel distortion: k1 < 0) are not an option
            out.append("--dist=" + argv[i + 1])
            i += 2
            continue
        if argv[i] == "--K":
            nums = []
            j = i + 1
            while j < len(argv) and len(nums) < 9 and _is_float(argv[j]):
                nums.append(argv[j])
                j += 1
            if len(nums) == 9:
                out += ["--K", ",".join(nums)]
                i = j
                continue
        out.append(argv[i])
        i += 1
    return out


def _parse_K(text):
    """The 9 numbers of --K (commas and/or spaces) as a checked 3 x 3 K."""
    from .calib import _check_K

    parts = [t for t in re.split(r"[,\s]+", text.strip()) if t]
    try:
        values = [float(t) for t in parts]
    except ValueError:
        bad = next(t for t in parts if not _is_float(t))
        raise UsageError(f"--K: expected 9 numbers fx,0,cx,0,fy,cy,0,0,1, got {bad!r}") \
            from None
    if len(values) != 9:
        raise UsageError(f"--K: expected 9 numbers fx,0,cx,0,fy,cy,0,0,1 (a 3 x 3 matrix row "
                         f"by row), got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise UsageError("--K: the numbers must be finite")
    try:
        return _check_K(np.array(values).reshape(3, 3), None, "--K")
    except fio.FormatError as exc:
        raise UsageError(exc.problem) from None


def _parse_dist(args):
    """The checked coefficients of --dist (canonical tuple), or ()."""
    from .distortion import check_coefficients

    text = getattr(args, "dist", None)
    if text is None:
        return ()
    if args.calib is not None:
        raise UsageError("--dist goes with --K, --fx or --fov; a --calib file gives its own "
                         "distortion coefficients")
    parts = [t for t in re.split(r"[,\s]+", text.strip()) if t]
    bad = [t for t in parts if not _is_float(t)]
    if bad or not parts:
        raise UsageError(f"--dist: expected 4, 5, 8, 12 or 14 numbers k1,k2,p1,p2[,k3...] "
                         f"(OpenCV's order), got {bad[0] if bad else text!r}")
    try:
        return check_coefficients([float(t) for t in parts])
    except ValueError as exc:
        raise UsageError(f"--dist: {exc}") from None


def _is_float(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def _camera_source(args):
    """Check the camera options before any input is read; --calib is read
    here.  Sets args.K_matrix (a 3 x 3 K or None) and args.calibration."""
    given = [name for name, on in (("--calib", args.calib is not None),
                                   ("--K", args.K is not None),
                                   ("--fx/--fy", args.fx is not None or args.fy is not None),
                                   ("--fov", args.fov is not None)) if on]
    if len(given) > 1:
        if given == ["--fx/--fy", "--fov"]:
            raise UsageError("give either --fx/--fy or --fov, not both")
        raise UsageError(f"give one camera: {' and '.join(given)} were both given")
    if (args.calib is not None or args.K is not None) and (args.cx is not None or
                                                           args.cy is not None):
        raise UsageError(f"--cx/--cy apply to --fx or --fov; {given[0]} gives the principal "
                         f"point")
    if args.camera is not None and args.calib is None:
        raise UsageError("--camera needs --calib")
    if args.unrectified and args.calib is None:
        raise UsageError("--unrectified needs --calib")
    args.K_matrix = args.calibration = None
    args.dist_coefficients = _parse_dist(args)
    if args.K is not None:
        args.K_matrix = _parse_K(args.K)
    elif args.calib is not None:
        camera = args.camera
        if camera is not None and camera.strip().lstrip("-").isdigit():
            camera = int(camera)
        with _reading(args.calib, "calibration"):
            try:
                cal = fio.read_calibration(args.calib, camera=camera,
                                           rectified=not args.unrectified)
            except ValueError as exc:
                if isinstance(exc, fio.FormatError):
                    raise
                raise Failure(_one_line(exc), 2) from None
        args.calibration = cal
        args.K_matrix = cal.K
    elif args.fov is not None and args.fov >= 180:
        raise UsageError(f"--fov must be below 180 degrees, got {args.fov}")
    elif args.fx is None and args.fov is None:
        if args.fy is not None:
            raise UsageError("--fy needs --fx")
        raise UsageError("the camera is needed: give --calib FILE, --K, or --fx (and "
                         "optionally --fy, --cx, --cy) or --fov")


def _camera(args, width, height, what="the flow is"):
    """The Camera for an image of width x height (after _camera_source).
    A calibration for another image size is a Failure (status 2)."""
    if not hasattr(args, "K_matrix"):
        _camera_source(args)
    if args.calibration is not None:
        try:
            args.calibration.check_size(width, height, what)
        except ValueError as exc:
            raise Failure(str(exc), 2) from None
    if args.calibration is not None:
        return args.calibration.to_camera()
    dist = getattr(args, "dist_coefficients", ())
    if args.K_matrix is not None:
        return Camera.from_K(args.K_matrix, dist=dist)
    if args.fov is not None:
        cam = Camera.from_fov(width, height, args.fov)
        fx = fy = cam.fx
    else:
        fx = args.fx
        fy = args.fy if args.fy is not None else args.fx
    cx = args.cx if args.cx is not None else 0.5 * (width - 1)
    cy = args.cy if args.cy is not None else 0.5 * (height - 1)
    return Camera(fx, fy, cx, cy, dist=dist)


def _plan_options(args):
    names = ("spacing", "mask_size", "separable", "sigma_n", "seed", "max_iterations",
             "pixel_check")
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def _context(args):
    if args.device is None:
        return default_context()
    from ._core import Context

    return Context(args.device)


def _robust_supported():
    return "robust" in inspect.signature(Plan.estimate).parameters


def _check_robust(args):
    if args.robust is not None and not _robust_supported():
        raise UsageError(f"--robust {args.robust} is not available in this build: "
                         f"flowmotion.Plan.estimate has no robust option")


def _estimate(plan, flow, args, mask):
    kwargs = {"method": args.method, "mask": mask}
    if args.robust is not None:
        kwargs["robust"] = args.robust
    return plan.estimate(flow, **kwargs)


def _weights(motion, shape):
    """Per-pixel robust weights (or inlier mask) carried by a Motion, if any."""
    for name in ("weights", "inlier_mask", "inliers"):
        value = getattr(motion, name, None)
        if value is not None:
            value = np.asarray(value)
            if value.shape == tuple(shape):
                return value.astype(np.float64)
    return None


_ERRNO_TEXT = {
    errno.ENOENT: "no such file or folder",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EISDIR: "is a folder, expected a file",
    errno.ENOTDIR: "a part of the path is not a folder",
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large for the file system or the process's limit",
    errno.EROFS: "read-only file system",
    errno.ENAMETOOLONG: "file name too long",
    errno.ELOOP: "too many levels of symbolic links",
    errno.EIO: "input/output error",
}


def _os_text(exc):
    """What an OSError says, in plain words and without '[Errno N]'."""
    text = _ERRNO_TEXT.get(exc.errno)
    if text is None:
        text = exc.strerror or str(exc) or type(exc).__name__
        text = text[:1].lower() + text[1:]
    return text


@contextlib.contextmanager
def _reading(path, what="input"):
    """Turn what reading ``path`` can raise into one Failure (status 2)
    naming the file: missing, unreadable, corrupt, too large for memory."""
    name = os.fspath(path)
    try:
        yield
    except fio.FormatError as exc:
        raise Failure(f"cannot read {exc.path or name!r}: {exc.problem}", 2) from None
    except OSError as exc:
        raise Failure(f"cannot read {exc.filename or name!r}: {_os_text(exc)}", 2) from None
    except MemoryError as exc:
        detail = f" ({exc})" if str(exc) else ""
        raise Failure(f"cannot read {name!r}: not enough memory for this {what}{detail}",
                      2) from None


@contextlib.contextmanager
def _writing(path):
    """As _reading, for an output (which atomic_write leaves as it was)."""
    name = os.fspath(path)
    try:
        yield
    except OSError as exc:
        target = exc.filename if exc.filename not in (None, "") else name
        raise Failure(f"cannot write {target!r}: {_os_text(exc)}", 2) from None
    except MemoryError:
        raise Failure(f"cannot write {name!r}: not enough memory", 2) from None


@contextlib.contextmanager
def _estimating(name, width, height):
    """Out of memory while estimating: the computation failed (status 1)."""
    try:
        yield
    except MemoryError as exc:
        detail = f" ({exc})" if str(exc) else ""
        raise Failure(f"not enough memory to estimate the motion of {name} "
                      f"({width}x{height}){detail}", 1) from None


def _check_output(path, option):
    """Before any work: the output can be created where it is asked for."""
    name = os.fspath(path)
    if name == "":
        raise UsageError(f"{option}: expected a file name, got ''")
    if os.path.isdir(name):
        raise UsageError(f"{option} {name!r}: is a folder, expected a file name")
    if os.path.exists(name) and not os.path.isfile(name):
        return  # a device or FIFO (/dev/null, /dev/stdout): written directly
    folder = os.path.dirname(os.path.abspath(name))
    if not os.path.isdir(folder):
        raise UsageError(f"{option} {name!r}: the folder {folder!r} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {name!r}: the folder {folder!r} is not writable")


def _check_flow_dir(path):
    name = os.fspath(path)
    if os.path.exists(name) and not os.path.isdir(name):
        raise UsageError(f"--flow-dir {name!r}: exists and is not a folder")
    parent = name
    while not os.path.exists(parent):  # the nearest existing folder must be writable
        up = os.path.dirname(os.path.abspath(parent))
        if up == parent:
            break
        parent = up
    if os.path.isdir(parent) and not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--flow-dir {name!r}: the folder {parent!r} is not writable")
    if os.path.exists(parent) and not os.path.isdir(parent):
        raise UsageError(f"--flow-dir {name!r}: {parent!r} is not a folder")


def _read_flow(path, npz_key=None):
    with _reading(path, "flow field"):
        if npz_key is None:
            return fio.read_flow(path)
        return fio.read_flow(path, npz_key=npz_key)


def _read_mask(path, shape):
    if path is None:
        return None
    with _reading(path, "mask"):
        mask = fio.read_mask(path)
    if mask.shape != tuple(shape):
        raise Failure(f"cannot use the mask {os.fspath(path)!r}: it is {mask.shape[1]}x"
                      f"{mask.shape[0]} but the flow is {shape[1]}x{shape[0]}; expected a mask "
                      f"of the flow's size", 2)
    return mask


def _num(x):
    """JSON-safe float (NaN/Inf -> null)."""
    x = float(x)
    return x if math.isfinite(x) else None


def motion_record(motion, camera, width, height) -> dict:
    """Every printed field of one estimate, JSON-ready (NaN and Inf as
    None): the one place the text, CSV and JSON outputs come from.  A new
    field goes here (and into RECORD_COLUMNS for its CSV columns)."""
    from .viz import focus_of_expansion

    foe = focus_of_expansion(motion.T, camera) if motion.has_translation else None
    iterative = _iterative(motion)
    rec = {
        "method": motion.method,
        "model": motion.model,
        "T": [_num(v) for v in motion.T],
        "omega": [_num(v) for v in motion.omega],
        "foe": None if foe is None else [_num(foe[0]), _num(foe[1])],
        "T_sigma_deg": _num(motion.T_sigma_deg) if motion.has_translation else None,
        "sigma_px": _num(motion.sigma_px),
        "kappa": _num(motion.kappa),
        # subspace methods: the pixel check's statistic (None: not computed)
        "pixel_check": _num(motion.pixel_check) if motion.pixel_check else None,
        "n_valid": motion.n_valid,
        "condition": _num(motion.condition),
        "residual": _num(motion.residual),
        "iterations": motion.iterations,
        # only for the methods that iterate (None: not applicable)
        "converged": motion.converged if iterative else None,
        "eigenvalues": [_num(v) for v in motion.eigenvalues],
        "n_constraints": motion.n_constraints,
        "sigma_n": _num(motion.sigma_n),
        "flags": _flag_list(motion.flags),
        "flag_bits": motion.flags,
        "warnings": _warnings(motion),
        "alternatives": [
            {"model": a.model, "T": [_num(v) for v in a.T], "omega": [_num(v) for v in a.omega],
             "T_sigma_deg": _num(a.T_sigma_deg) if a.has_translation else None,
             "delta": _num(a.delta)}
            for a in motion.alternatives],
        "width": width,
        "height": height,
        "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy},
    }
    weights = _weights(motion, (height, width))
    if weights is not None:
        rec["mean_weight"] = _num(np.nanmean(weights))
    return rec


# the methods whose answer comes from an iteration (a robust fit always does)
_ONE_SHOT = ("bh-translation", "bh-rotation", "bh-translation-wz", "bh-translation-uv",
             "subspace-biased", "subspace-dithered", "subspace-unbiased", "subspace-whitened")


def _iterative(motion) -> bool:
    if motion.method == "auto":
        return motion.model in ("translation", "general")
    return motion.method not in _ONE_SHOT or motion.weights is not None


def _flag_list(flags) -> list:
    from ._core import _flag_names
    return _flag_names(flags)


def _warnings(motion) -> list:
    """What a user must know before trusting the estimate, in words."""
    out = []
    if motion.model == "none":
        out.append("no motion: the flow is zero (or below 1e-6 px rms)")
    if motion.weak_translation:
        out.append("weak translation: the flow is (close to) a pure rotation, T is not "
                   "determined")
    if motion.ambiguous:
        if motion.alternatives:
            a = motion.alternatives[0]
            what = (f"T = ({', '.join(f'{v:.4f}' for v in a.T)})" if a.has_translation
                    else "no translation")
            out.append(f"ambiguous: the {a.model} alternative {what} fits about as well "
                       f"(delta {a.delta:.3g})")
        else:
            out.append("ambiguous: another solution fits about as well")
    if motion.inconsistent:
        a = motion.alternatives[0] if motion.alternatives else None
        what = (f": it gives T = ({', '.join(f'{v:.4f}' for v in a.T)}) +- "
                f"{a.T_sigma_deg:.2g} deg" if a is not None else "")
        out.append(f"inconsistent: the pixel-level ML_2 fit rejects this constraint estimate "
                   f"(pixel check {motion.pixel_check:.3g} > 18.4; correlated flow errors?)"
                   f"{what}; prefer --method auto")
    if motion.sign_uncertain:
        out.append("sign uncertain: the depth sign does not decide between T and -T")
    return out


#: up to this many alternatives get CSV columns (fm_motion's FM_MAX_ALTERNATIVES)
MAX_ALTERNATIVES = 4
_ALT_FIELDS = ("model", "T_x", "T_y", "T_z", "omega_x", "omega_y", "omega_z", "T_sigma_deg",
               "delta")
#: CSV columns of a motion_record, in order (flatten_record's names).
RECORD_COLUMNS = (("method", "T_x", "T_y", "T_z", "omega_x", "omega_y", "omega_z",
                   "foe_x", "foe_y", "model", "T_sigma_deg", "sigma_px", "kappa", "pixel_check",
                   "n_valid",
                   "condition", "residual", "iterations", "converged", "eigenvalues_0",
                   "eigenvalues_1", "eigenvalues_2", "n_constraints", "sigma_n", "flags",
                   "flag_bits", "warnings", "n_alternatives")
                  + tuple(f"alternatives_{i}_{f}" for i in range(MAX_ALTERNATIVES)
                          for f in _ALT_FIELDS)
                  + ("width", "height", "camera_fx", "camera_fy", "camera_cx", "camera_cy",
                     "mean_weight"))
_XYZ = "xyz"
_SPATIAL = ("T", "omega", "foe")  # vectors named by axis; other lists by index
_JOINED = ("flags", "warnings")  # lists of words: one cell, "; "-separated


def flatten_record(rec) -> dict:
    """A record's fields as CSV cells: a list becomes one column per entry
    (``T_x`` for the vectors T, omega, foe; ``eigenvalues_0`` otherwise), a
    list of lists one per entry (``cov_xy``, or ``name_0_1``), a dict one
    per key (``camera_fx``); None (NaN, or no FOE) an empty cell, booleans
    0 / 1, floats in full precision (repr)."""
    out = {}

    def cell(v):
        if v is None:
            return ""
        if isinstance(v, bool):
            return int(v)
        if isinstance(v, float):
            return repr(v)
        return v

    for key, value in rec.items():
        if key in _JOINED and isinstance(value, (list, tuple)):
            out[key] = "; ".join(str(v) for v in value)
            continue
        if key == "alternatives" and isinstance(value, (list, tuple)):
            out["n_alternatives"] = len(value)
            for i, alt in enumerate(value):
                for k, v in flatten_record(alt).items():
                    out[f"alternatives_{i}_{k}"] = v
            continue
        if isinstance(value, dict):
            for k, v in value.items():
                out[f"{key}_{k}"] = cell(v)
        elif isinstance(value, (list, tuple)):
            axes = key in _SPATIAL or (value and isinstance(value[0], (list, tuple))
                                       and len(value) <= 3)
            for i, v in enumerate(value):
                a = _XYZ[i] if axes and i < 3 else str(i)
                if isinstance(v, (list, tuple)):
                    for j, w in enumerate(v):
                        b = _XYZ[j] if axes and j < 3 else str(j)
                        out[f"{key}_{a}{b}" if axes else f"{key}_{a}_{b}"] = cell(w)
                else:
                    out[f"{key}_{a}"] = cell(v)
        elif value is None:
            continue  # empty cells (no FOE; a field this estimate does not have)
        else:
            out[key] = cell(value)
    return out


def _text(rec, name):
    T, w = rec["T"], rec["omega"]
    cam = rec["camera"]

    def fmt(v, spec):
        return "nan" if v is None else format(v, spec)

    model = rec.get("model", "general")
    has_t = model in ("translation", "general")
    lines = [
        f"{name}: {rec['width']}x{rec['height']}, camera fx={cam['fx']:.6g} fy={cam['fy']:.6g} "
        f"cx={cam['cx']:.6g} cy={cam['cy']:.6g}, method {rec['method']}, "
        f"{rec['n_valid']} valid pixels",
        f"model     = {model}" + {"none": " (no motion)", "rotation": " (no translation)",
                                  "translation": " (no rotation)"}.get(model, ""),
    ]
    if has_t:
        sig = rec.get("T_sigma_deg")
        lines.append(f"T         = ({', '.join(fmt(v, '.6f') for v in T)})"
                     + ("" if sig is None else f" +- {sig:.3g} deg (1 sigma)"))
    else:
        lines.append("T         = none")
    if model != "none":
        lines.append(f"omega     = ({', '.join(fmt(v, '.4e') for v in w)}) rad/frame")
    lines.append("FOE       = " + ("none (Tz = 0 or no translation)" if rec["foe"] is None else
                                   f"({rec['foe'][0]:.2f}, {rec['foe'][1]:.2f}) px"))
    if model != "none":
        lines.append(f"noise     = {fmt(rec.get('sigma_px'), '.3g')} px (from the residuals), "
                     f"kappa = {fmt(rec.get('kappa'), '.3g')}")
    tail = f"condition = {fmt(rec['condition'], '.4g')}, residual = {fmt(rec['residual'], '.4g')}"
    tail += f", iterations = {rec['iterations']}"
    if rec["converged"] is not None:
        tail += f", converged = {'yes' if rec['converged'] else 'no'}"
    lines.append(tail)
    if rec.get("flags"):
        lines.append("flags     = " + ", ".join(rec["flags"]))
    for warning in rec.get("warnings", ()):
        lines.append(f"warning: {warning}")
    for i, a in enumerate(rec.get("alternatives", ())):
        at = ("T = (" + ", ".join(fmt(v, ".4f") for v in a["T"]) + ")"
              if a["model"] in ("translation", "general") else "T = none")
        lines.append(f"alternative {i + 1}: {a['model']}, {at}, omega = ("
                     + ", ".join(fmt(v, ".3e") for v in a["omega"]) + f"), delta = "
                     f"{fmt(a['delta'], '.3g')}")
    if "mean_weight" in rec:
        lines.append(f"mean robust weight = {fmt(rec['mean_weight'], '.4f')}")
    return "\n".join(lines)


class _Rows:
    """Writes records as CSV (header first, the given leading columns, the
    record's columns, then ``trailing``) or JSON lines, flushing each."""

    def __init__(self, out, as_json, leading, trailing=()):
        self.out, self.as_json = out, as_json
        self.writer = None
        if not as_json:
            self.writer = csv.DictWriter(out, fieldnames=list(leading) + list(RECORD_COLUMNS)
                                         + list(trailing), restval="",
                                         lineterminator="\n", extrasaction="ignore")
            self.writer.writeheader()

    def write(self, lead, rec=None, **trailing):
        if self.as_json:
            self.out.write(json.dumps({**lead, **(rec or {}), **trailing}) + "\n")
        else:
            row = {k: ("" if v is None else v) for k, v in lead.items()}
            row.update(flatten_record(rec or {}))
            row.update({k: ("" if v is None else v) for k, v in trailing.items()})
            self.writer.writerow(row)
        self.out.flush()  # each row reaches stdout, or the output's temporary file, at once


# ---------------------------------------------------------------------------
# commands
# ---------------------------------------------------------------------------
def _has_magic(text):
    return any(c in text for c in "*?[")


def _expand(items, suffixes, what, option):
    """Inputs as the commands take them: a folder gives its files with
    ``suffixes`` (not hidden, not in sub-folders) in natural order, a
    pattern that is not itself an existing name is expanded (natural
    order), anything else is taken as a file name (read, or refused, later).
    Returns (names, whether a folder or pattern was among the items)."""
    from .frames import natural_key

    names, expanded = [], False
    for item in items:
        text = os.fspath(item)
        if os.path.isdir(text):
            inside = [n for n in os.listdir(text) if not n.startswith(".")
                      and n.lower().endswith(suffixes)
                      and os.path.isfile(os.path.join(text, n))]
            if not inside:
                raise UsageError(f"the folder {text!r} holds no {what} ({', '.join(suffixes)})")
            names += [os.path.join(text, n) for n in sorted(inside, key=natural_key)]
            expanded = True
        elif not os.path.lexists(text) and _has_magic(text):
            found = [n for n in glob.glob(text) if not os.path.isdir(n)]
            if not found:
                raise UsageError(f"{option}: no file matches the pattern {text!r}")
            names += sorted(found, key=natural_key)
            expanded = True
        else:
            names.append(text)
    return names, expanded


class _Plans:
    """Plans by flow size (a few kept, the oldest closed), for estimate."""

    def __init__(self, ctx, args):
        self.ctx, self.args, self.plans = ctx, args, {}

    def get(self, width, height, camera):
        key = (width, height, camera)
        plan = self.plans.pop(key, None)
        if plan is None:
            plan = self.ctx.plan(width, height, camera, **_plan_options(self.args))
            while len(self.plans) >= _PLAN_CACHE:
                self.plans.pop(next(iter(self.plans))).close()
        self.plans[key] = plan
        return plan

    def close(self):
        for plan in self.plans.values():
            plan.close()
        self.plans.clear()


def _estimate_file(name, args, plans):
    """The record of one flow file, or a Failure naming it."""
    flow = _read_flow(name, args.npz_key)
    height, width = flow.shape[:2]
    camera = _camera(args, width, height, f"the flow {os.path.basename(name)!r} is")
    mask = args.mask_array
    if mask is not None and mask.shape != (height, width):
        raise Failure(f"cannot use the mask {os.fspath(args.mask)!r}: it is {mask.shape[1]}x"
                      f"{mask.shape[0]} but the flow {name!r} is {width}x{height}; expected a "
                      f"mask of the flow's size", 2)
    try:
        with _estimating(name, width, height):
            motion = _estimate(plans.get(width, height, camera), flow, args, mask)
    except FlowmotionError as exc:
        raise Failure(f"{name}: {_one_line(exc)}",
                      2 if isinstance(exc, ValueError) else 1) from None
    return motion_record(motion, camera, width, height)


def _cmd_estimate(args, out):
    _check_robust(args)
    if args.json and args.csv:
        raise UsageError("give --json or --csv, not both")
    files, expanded = _expand(args.flows, fio.FLOW_SUFFIXES, "flow files", "FLOW")
    _camera_source(args)
    text_mode = (len(args.flows) == 1 and not expanded and args.output is None
                 and not args.csv)
    if args.output is not None:
        _check_output(args.output, "-o")
    args.mask_array = None
    if args.mask is not None:  # read once, checked against each flow's size
        with _reading(args.mask, "mask"):
            args.mask_array = fio.read_mask(args.mask)
    ctx = _context(args)
    plans = _Plans(ctx, args)
    if text_mode:  # one file by name: a summary (or one JSON line); errors end the command
        try:
            rec = _estimate_file(files[0], args, plans)
        finally:
            plans.close()
        if args.json:
            out.write(json.dumps({"file": files[0], **rec}) + "\n")
        else:
            out.write(_text(rec, files[0]) + "\n")
        return 0
    failed = 0
    with contextlib.ExitStack() as stack:
        stack.callback(plans.close)
        if args.output is not None:
            with _writing(args.output):
                out = stack.enter_context(fio.atomic_write(args.output, "w", newline=""))
            args.output_started = True
        rows = _Rows(out, args.json, ("file",), ("error",))
        bar = _progress(args, len(files), "file", "flowmotion estimate")
        if bar is not None:
            stack.callback(bar.close)
        for name in files:
            try:
                rec = _estimate_file(name, args, plans)
            except Failure as exc:
                if args.stop_on_error:
                    raise
                failed += 1
                message = str(exc)
                _note(bar, f"{_PROG}: error: {message}")
                rows.write({"file": name}, error=message)
            else:
                rows.write({"file": name}, rec, **({} if args.json else {"error": ""}))
            if bar is not None:
                bar.update(1)
        if args.output is not None:
            with _writing(args.output):
                stack.close()
    if failed:
        sys.stderr.write(f"{_PROG}: {failed} of {len(files)} files failed (their rows give "
                         f"the error)\n")
        return 1
    return 0


def _note(bar, line):
    """A line on stderr that does not break the progress bar."""
    if bar is not None:
        bar.write(line, file=sys.stderr)
    else:
        sys.stderr.write(line + "\n")


def _hs_kwargs(args) -> dict:
    """The Horn-Schunck options given on the command line."""
    kwargs = {k: getattr(args, k) for k in ("alpha", "levels", "iterations", "warps")
              if getattr(args, k) is not None}
    if getattr(args, "one_way", False):
        kwargs["symmetric"] = False
    return kwargs


def _horn_schunck():
    """flowmotion.flow.horn_schunck, or a UsageError saying it is missing."""
    try:
        from . import flow as flow_module
    except ModuleNotFoundError as exc:
        if exc.name == __package__ + ".flow":
            raise UsageError("'flowmotion frames' needs flowmotion.flow.horn_schunck, which "
                             "this build does not have") from None
        raise
    fn = getattr(flow_module, "horn_schunck", None)
    if fn is None:
        raise UsageError("'flowmotion frames' needs flowmotion.flow.horn_schunck, which "
                         "this build does not have")
    return fn


def _frame_sizes(images):
    """Check every frame's header (exists, regular file, format, pixel
    limit) and that all frames have the first one's size: (width, height)."""
    from .frames import _sniff_video

    size = None
    for name in images:
        with _reading(name, "frame"):
            try:
                w, h = fio.image_size(name)
            except fio.FormatError:
                try:
                    video = _sniff_video(fio._head(name, 192))
                except (OSError, ValueError):
                    video = False
                if video:
                    raise UsageError(f"{os.fspath(name)!r} is a video: give one video on its "
                                     f"own, or image files") from None
                raise
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            raise Failure(f"cannot use the frame {os.fspath(name)!r}: it is {w}x{h}, the first "
                          f"frame {os.fspath(images[0])!r} is {size[0]}x{size[1]}; expected "
                          f"frames of one size", 2)
    return size


def _progress(args, total, unit, desc):
    """A tqdm bar on stderr (shown on a terminal only), or None."""
    if args.no_progress:
        return None
    tqdm = fio._require("tqdm", "tqdm", "the progress bar of the command line").tqdm
    return tqdm(total=total, unit=unit, desc=desc, file=sys.stderr, disable=None,
                dynamic_ncols=True)


def _video_frames(path):
    """Frames of a video, each read error a Failure naming the file."""
    from .frames import video_frames

    it = video_frames(path)
    while True:
        with _reading(path, "video frame"):
            try:
                frame = next(it)
            except StopIteration:
                return
        yield frame


def _image_frames(paths):
    from .frames import Frame

    for i, name in enumerate(paths):
        with _reading(name, "frame"):
            image = fio.read_gray(name)
        yield Frame(i, None, image)


def _frames_inputs(args):
    """(kind, names or video path, (width, height), video info or None)."""
    from . import frames as fr

    names, expanded = _expand(args.images, fr.IMAGE_SUFFIXES + fr.VIDEO_SUFFIXES,
                              "images or videos", "IMG")
    if len(names) == 1:
        with _reading(names[0], "video"):
            if fr.is_video(names[0]):
                info = fr.video_info(names[0])
                return "video", names[0], (info.width, info.height), info
    if len(names) < 2:
        raise UsageError("frames needs at least two images (one pair), or one video file")
    return "images", names, _frame_sizes(names), None


def _cmd_frames(args, out):
    # 1. arguments and inputs, before anything is computed or written
    _check_robust(args)
    horn_schunck = _horn_schunck()
    hs_kwargs = _hs_kwargs(args)
    _camera_source(args)
    if args.output is not None:
        _check_output(args.output, "-o")
    if args.flow_dir is not None:
        _check_flow_dir(args.flow_dir)
    kind, source, (width, height), info = _frames_inputs(args)
    camera = _camera(args, width, height, "the frames are")
    mask = _read_mask(args.mask, (height, width))
    if kind == "video":
        frames = _video_frames(source)
        pairs = info.frames - 1 if info.frames else None
    else:
        frames = _image_frames(source)
        pairs = len(source) - 1
    ctx = _context(args)
    if "context" in inspect.signature(horn_schunck).parameters:
        hs_kwargs["context"] = ctx
    with contextlib.ExitStack() as stack:
        with _estimating("the frames", width, height):
            plan = stack.enter_context(ctx.plan(width, height, camera, **_plan_options(args)))
        if args.flow_dir is not None:
            with _writing(args.flow_dir):
                os.makedirs(args.flow_dir, exist_ok=True)
        # 2. compute, streaming the rows into the output's temporary file
        if args.output is not None:
            with _writing(args.output):
                out = stack.enter_context(fio.atomic_write(args.output, "w", newline=""))
            args.output_started = True
        rows = _Rows(out, args.json, ("pair", "frame0", "frame1", "t0", "t1"))
        bar = _progress(args, pairs, "pair", "flowmotion frames")
        if bar is not None:
            stack.callback(bar.close)

        def label(frame):
            return frame.index if kind == "video" else os.fspath(source[frame.index])

        prev = next(frames, None)
        i = -1
        for i, cur in enumerate(frames):
            if cur.image.shape != prev.image.shape:  # the file changed since its header was read
                raise Failure(f"cannot use the frame {label(cur)!r}: it is {cur.image.shape[1]}x"
                              f"{cur.image.shape[0]}, the first frame {width}x{height}", 2)
            where = (f"pair {i} (frames {prev.index} -> {cur.index} of {source})"
                     if kind == "video" else f"pair {i} ({label(prev)} -> {label(cur)})")
            try:
                with _estimating(where, width, height):
                    flow = np.asarray(horn_schunck(prev.image, cur.image, **hs_kwargs))
                    if flow.shape != (height, width, 2):
                        raise FlowmotionError(f"horn_schunck returned shape {flow.shape}, "
                                              f"expected {(height, width, 2)}")
                    motion = _estimate(plan, flow, args, mask)
            except FlowmotionError as exc:
                raise Failure(f"{where}: {_one_line(exc)}",
                              2 if isinstance(exc, ValueError) else 1) from None
            if args.flow_dir is not None:
                target = os.path.join(args.flow_dir, f"flow_{i:05d}.flo")
                with _writing(target):
                    fio.write_flo(target, flow)
            rec = motion_record(motion, camera, width, height)
            rows.write({"pair": i, "frame0": label(prev), "frame1": label(cur),
                        "t0": prev.time, "t1": cur.time}, rec)
            prev = cur
            if bar is not None:
                bar.update(1)
        if i < 0:
            count = 0 if prev is None else 1
            raise Failure(f"cannot use {os.fspath(source)!r}: it holds {count} frame"
                          f"{'' if count == 1 else 's'}; expected at least two", 2)
        if kind == "video" and info.frames and info.frames != i + 2:
            _note(bar, f"{_PROG}: note: {source}: the header announced {info.frames} frames, "
                       f"{i + 2} were decoded")
        # 3. the output replaces the old file when the ExitStack closes it
        if args.output is not None:
            with _writing(args.output):
                stack.close()
    return 0


def _cmd_plot(args, out):
    # 1. arguments and inputs, before anything is computed or written
    _check_robust(args)
    fio._require("matplotlib", "matplotlib", "flowmotion plot")  # before any work
    from . import viz

    _camera_source(args)
    _check_output(args.output, "-o")
    try:
        fmt = viz.figure_format(args.output)
    except ValueError as exc:
        raise UsageError(f"-o: {exc}") from None
    if len(args.inputs) > 2:
        raise UsageError(f"plot takes one flow file or two frames, got {len(args.inputs)} "
                         f"inputs")
    if not 10 <= args.dpi <= 1200:
        raise UsageError(f"--dpi: expected a whole number from 10 to 1200, got {args.dpi}")
    if args.step is not None and args.step < 1:
        raise UsageError(f"--step: expected a positive whole number of pixels, got {args.step}")
    hs_kwargs = _hs_kwargs(args)
    if len(args.inputs) == 2:  # two frames: Horn-Schunck flow, drawn on the first
        if args.frame is not None:
            raise UsageError("--frame goes with a flow file; with two frames the first is "
                             "drawn")
        if args.npz_key is not None:
            raise UsageError("--npz-key goes with a flow file, not with two frames")
        first = os.fspath(args.inputs[0])
        if first.lower().endswith((".flo", ".npy", ".npz")):
            raise UsageError(f"{first!r} is a flow file: plot takes one flow file (its frame "
                             f"with --frame IMG) or two frames")
        horn_schunck = _horn_schunck()
        width, height = _frame_sizes(args.inputs)
        title = " -> ".join(os.path.basename(os.fspath(n)) for n in args.inputs)
        flow = None
    else:
        if hs_kwargs:
            raise UsageError(f"--{next(iter(hs_kwargs))} goes with two frames, not with a "
                             f"flow file")
        flow = _read_flow(args.inputs[0], args.npz_key)
        height, width = flow.shape[:2]
        title = os.path.basename(os.fspath(args.inputs[0]))
    camera = _camera(args, width, height,
                     "the frames are" if flow is None else "the flow is")
    mask = _read_mask(args.mask, (height, width))
    frame = None
    frame_name = args.inputs[0] if flow is None else args.frame
    if frame_name is not None:
        with _reading(frame_name, "frame"):
            frame = fio.read_gray(frame_name)
        if frame.shape != (height, width):
            raise Failure(f"cannot use the frame {os.fspath(frame_name)!r}: it is "
                          f"{frame.shape[1]}x{frame.shape[0]}, the flow {width}x{height}; "
                          f"expected the first frame of the flow's pair", 2)
    # 2. compute
    ctx = _context(args)
    if flow is None:
        with _reading(args.inputs[1], "frame"):
            frame1 = fio.read_gray(args.inputs[1])
        if frame1.shape != frame.shape:  # the file changed since its header was read
            raise Failure(f"cannot use the frame {os.fspath(args.inputs[1])!r}: it is "
                          f"{frame1.shape[1]}x{frame1.shape[0]}, the first {width}x{height}", 2)
        if "context" in inspect.signature(horn_schunck).parameters:
            hs_kwargs["context"] = ctx
        with _estimating(title, width, height):
            try:
                flow = np.asarray(horn_schunck(frame, frame1, **hs_kwargs))
            except FlowmotionError as exc:
                raise Failure(f"{title}: {_one_line(exc)}",
                              2 if isinstance(exc, ValueError) else 1) from None
    with _estimating(title, width, height):
        with ctx.plan(width, height, camera, **_plan_options(args)) as plan:
            motion = _estimate(plan, flow, args, mask)
            depth = plan.depth(flow, motion, mask=mask) if motion.has_translation else None
    weights = _weights(motion, (height, width))
    if camera.dist:
        # viz resamples flow, frame and mask onto the pinhole grid, where
        # depth, weights and the focus of expansion are
        title = (args.title or title) + " (undistorted)"
        args.title = None
    # 3. the picture replaces an old file only once it is complete
    args.output_started = True
    with _writing(args.output):
        fig = viz.motion_figure(flow, motion, camera, depth=depth, weights=weights,
                                frame=frame, mask=mask, title=args.title or title,
                                max_flow=args.max_flow, robust=args.robust, step=args.step,
                                dpi=args.dpi)
        viz.save_figure(fig, args.output, dpi=args.dpi, format=fmt)
    out.write(f"wrote {args.output}\n")
    return 0


def _cmd_trajectory(args, out):
    from . import frames as fr
    from . import sequence as sq

    # 1. arguments and inputs, before anything is computed or written
    _check_robust(args)
    if args.no_robust and args.robust is not None:
        raise UsageError("give --robust or --no-robust, not both")
    robust = None if args.no_robust else (args.robust or sq._DEFAULT)
    fmt = args.format
    if args.output is not None:
        _check_output(args.output, "-o")
        if fmt is None:
            try:
                fmt = sq.format_of(args.output)
            except ValueError:
                raise UsageError(f"-o {os.fspath(args.output)!r}: cannot tell the format from "
                                 f"the name; use .txt or .tum (TUM), .csv or .json, or give "
                                 f"--format") from None
    fmt = fmt or "tum"
    if args.plot is not None:
        _check_output(args.plot, "--plot")
        fio._require("matplotlib", "matplotlib", "flowmotion trajectory --plot")
        ext = os.path.splitext(os.fspath(args.plot))[1].lstrip(".").lower() or "png"
        from matplotlib.figure import Figure
        supported = Figure().canvas.get_supported_filetypes()
        if ext not in supported:
            raise UsageError(f"--plot {os.fspath(args.plot)!r}: cannot write a figure as "
                             f"{ext!r}; expected one of {', '.join(sorted(supported))}")
    hs_kwargs = _hs_kwargs(args)
    _camera_source(args)
    suffixes = fio.FLOW_SUFFIXES if args.flows else (
        fr.IMAGE_SUFFIXES + fr.VIDEO_SUFFIXES + sq._FLOW_ONLY)
    names, _ = _expand(args.inputs, suffixes, "flow files" if args.flows else
                       "images, videos or flow files", "INPUT")
    flow_names = [n for n in names if n.lower().endswith(sq._FLOW_ONLY)]
    if args.flows or (flow_names and len(flow_names) == len(names)):
        kind = "flows"
        for name in names:
            with _reading(name, "flow field"):
                fio._open_regular(name)[0].close()
        first = _read_flow(names[0], args.npz_key)
        height, width = first.shape[:2]
        first = None
        items = names
        if args.npz_key is not None:
            items = _npz_items(names, args.npz_key)
        what = "the flow is"
    elif flow_names:
        raise UsageError(f"the inputs mix flow files ({flow_names[0]!r}) and images; give "
                         f"one kind (--flows for KITTI PNG flow)")
    else:
        if args.npz_key is not None:
            raise UsageError("--npz-key applies to flow inputs")
        kind = "images"
        if len(names) == 1:
            with _reading(names[0], "video"):
                if fr.is_video(names[0]):
                    kind = "video"
                    info = fr.video_info(names[0])
                    width, height = info.width, info.height
                    items = names[0]
        if kind == "video":
            if args.fps is not None:
                raise UsageError("--fps applies to images and flow files: a video has its own "
                                 "timestamps")
        elif len(names) < 2:
            raise UsageError("a trajectory needs at least two frames (one pair), one video, "
                             "or flow files")
        else:
            kind, items = "frames", names
            width, height = _frame_sizes(names)
        what = "the frames are"
    camera = _camera(args, width, height, what)
    mask = _read_mask(args.mask, (height, width))
    ctx = _context(args)
    # 2. compute
    options = dict(_plan_options(args))
    def warn(message, category, filename, lineno, file=None, line=None):
        """Warnings (a held scale, a suspect flow) as one line each."""
        text = f"{_PROG}: warning: {_one_line(message)}"
        try:
            fio._require("tqdm", "tqdm", "the progress bar").tqdm.write(text, file=sys.stderr)
        except ImportError:  # pragma: no cover - tqdm is a dependency
            sys.stderr.write(text + "\n")

    try:
        with _estimating("the sequence", width, height), warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = warn
            traj = sq.trajectory(items, camera, kind=kind, method=args.method, robust=robust,
                                 mask=mask, fps=args.fps, flow_options=hs_kwargs or None,
                                 context=ctx, min_parallax_px=args.min_parallax,
                                 progress=not args.no_progress, **options)
    except sq.SequenceError as exc:
        raise Failure(_one_line(exc), 2 if isinstance(exc.cause, ValueError) else 1) from None
    except fio.FormatError as exc:
        raise Failure(f"cannot read {exc.path!r}: {exc.problem}", 2) from None
    except OSError as exc:
        raise Failure(f"cannot read {exc.filename!r}: {_os_text(exc)}", 2) from None
    # 3. outputs, each atomically
    text = sq.trajectory_text(traj, fmt)
    if args.output is not None:
        args.output_started = True
        with _writing(args.output):
            with fio.atomic_write(args.output, "w", newline="") as f:
                f.write(text)
    else:
        out.write(text)
    if args.plot is not None:
        with _writing(args.plot):
            sq.plot_trajectory(traj, args.plot)
    r = traj.ratios[np.isfinite(traj.ratios)]
    held = sum(s.status == "held" for s in traj.steps)
    still = sum(s.status == "no-translation" for s in traj.steps)
    line = (f"{_PROG}: {len(traj.steps) + 1} poses ({len(traj.steps)} pairs, method "
            f"{traj.method}{', robust ' + traj.robust if traj.robust else ''}), path length "
            f"{traj.path_length:.6g} (units of the first pair's |T|)")
    if r.size:
        line += f"; scale ratios {r.min():.4f}..{r.max():.4f}"
    if held:
        line += f"; {held} pair{'s' if held > 1 else ''} with an unknown scale (held)"
    if still:
        line += f"; {still} without translation"
    sys.stderr.write(line + (f"; wrote {args.output}" if args.output else "") +
                     (f" and {args.plot}" if args.plot else "") + "\n")
    return 0


def _npz_items(names, key):
    """Flow arrays of .npz files read with --npz-key, one at a time."""
    for name in names:
        yield _read_flow(name, key)


def _cmd_devices(args, out):
    devices = list_devices()
    out.write("OpenCL devices:\n")
    for line in devices:
        out.write(f"  {line}\n")
    if not devices:
        out.write("  (none)\n")
    ctx = _context(args)
    env = os.environ.get("FLOWMOTION_DEVICE")
    how = (f"--device {args.device}" if args.device is not None else
           f"FLOWMOTION_DEVICE={env}" if env else "the first CPU device")
    out.write(f"default Context uses: {ctx.device_name} ({how})\n")
    return 0


def _parser():
    p = _Parser(prog=_PROG, description="Camera motion from dense optical flow "
                                        "(libflowmotion).")
    from . import __version__

    p.add_argument("--version", action="version", version=f"flowmotion {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    e = sub.add_parser("estimate", help="motion from flow files (.flo, KITTI PNG, .npy/.npz)",
                       description="Estimate T, Omega from flow files: .flo, KITTI PNG, .npy "
                                   "or .npz holding (H, W, 2). Inputs may be files, folders "
                                   "(every flow file inside, natural order) or quoted "
                                   "patterns ('flows/*.flo'). One file by name prints a "
                                   "summary; otherwise one CSV row (or JSON line) per file.")
    e.add_argument("flows", nargs="+", metavar="FLOW",
                   help="flow files, folders of them, or quoted patterns")
    _add_camera(e)
    _add_estimator(e)
    e.add_argument("--json", action="store_true", help="JSON lines (one object per file)")
    e.add_argument("--csv", action="store_true",
                   help="CSV even for one file (the default for several)")
    e.add_argument("-o", "--output", help="write the rows to this file (default: stdout)")
    e.add_argument("--npz-key", metavar="KEY", help="the array of a .npz holding several")
    e.add_argument("--stop-on-error", action="store_true",
                   help="stop at the first file that fails (default: a row with its error, "
                        "then go on)")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_estimate)

    f = sub.add_parser("frames", help="Horn-Schunck flow then motion for a video or frames",
                       description="For each consecutive pair of frames of a video (MP4, "
                                   "MKV, AVI, ...: pip install 'flowmotion[video]') or of "
                                   "images (files, folders, quoted patterns): flow by "
                                   "flowmotion.flow.horn_schunck, then the motion; one CSV "
                                   "row (or JSON line) per pair, with the frames' times for "
                                   "a video.")
    f.add_argument("images", nargs="+", metavar="IMG",
                   help="one video, or images (PNG, PGM/PPM, JPEG, TIFF, BMP, WebP, ...), "
                        "folders of images, quoted patterns, in order")
    _add_camera(f)
    _add_estimator(f)
    _add_hs_options(f, "Horn-Schunck flow (defaults: flowmotion.flow's)")
    f.add_argument("--json", action="store_true", help="JSON lines instead of CSV")
    f.add_argument("-o", "--output", help="write the rows to this file (default: stdout)")
    f.add_argument("--flow-dir", help="also write each pair's flow as DIR/flow_NNNNN.flo")
    f.add_argument("--no-progress", action="store_true", help="no progress bar")
    f.set_defaults(func=_cmd_frames)

    q = sub.add_parser("plot", help="picture of the motion: derotated flow and focus of "
                                    "expansion on the frame, flow, depth, robust weights",
                       description="Write a picture (PNG, or the format of the name: .jpg, "
                                   ".pdf, .svg, ...) of one estimate: the derotated flow "
                                   "(flow minus the rotation's) as arrows on the first frame "
                                   "(two frames given, or --frame) or on the flow's colours, "
                                   "with the focus of expansion and its confidence region "
                                   "when the estimate has a covariance; the flow in the "
                                   "Middlebury colours; the relative depth; the robust "
                                   "weights. Masked and invalid pixels and the robust fit's "
                                   "rejected pixels are marked. Needs matplotlib "
                                   "(pip install 'flowmotion[plot]').")
    q.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="a flow file (.flo, KITTI PNG, .npy or .npz), or two frames (any "
                        "image format; flow by Horn-Schunck)")
    q.add_argument("-o", "--output", required=True, metavar="OUT.png",
                   help="picture to write (.png, .jpg, .pdf, .svg, .tif, .webp, ...)")
    _add_camera(q)
    _add_estimator(q)
    q.add_argument("--frame", metavar="IMG",
                   help="with a flow file: its first frame, drawn under the arrows")
    q.add_argument("--npz-key", metavar="KEY", help="the array of a .npz holding several")
    q.add_argument("--max-flow", type=_positive,
                   help="flow magnitude of full saturation (default: the largest)")
    q.add_argument("--step", type=int, metavar="PX",
                   help="spacing of the arrows in pixels (default: about 24 across)")
    q.add_argument("--title", help="figure title (default: the input's name)")
    q.add_argument("--dpi", type=int, default=100, help="resolution (default 100)")
    _add_hs_options(q, "Horn-Schunck flow, with two frames (defaults: flowmotion.flow's)")
    q.set_defaults(func=_cmd_plot)

    t = sub.add_parser("trajectory", help="camera poses of a sequence (TUM, CSV, JSON)",
                       description="Camera poses of a sequence: frames (a video, images, "
                                   "folders, quoted patterns; Horn-Schunck flow of each "
                                   "consecutive pair) or flow files, one per pair. Per pair "
                                   "T and Omega, the relative scale of consecutive pairs "
                                   "from their depth maps, poses composed with one global "
                                   "scale unknown (the first pair's |T| = 1). Output: TUM "
                                   "(timestamp tx ty tz qx qy qz qw, camera-to-world, as evo "
                                   "reads it), CSV or JSON.")
    t.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="one video, images, folders or quoted patterns of them, or flow files "
                        "(.flo, .npy, .npz; --flows for KITTI PNG)")
    _add_camera(t)
    from .sequence import DEFAULT_METHOD
    _add_estimator(t, default_method=DEFAULT_METHOD)
    t.add_argument("--no-robust", action="store_true",
                   help="plain least squares (default: --robust tukey, or auto's own)")
    _add_hs_options(t, "Horn-Schunck flow (defaults: flowmotion.flow's)")
    t.add_argument("--flows", action="store_true",
                   help="the inputs are flow files (needed for KITTI PNG flow)")
    t.add_argument("--npz-key", metavar="KEY", help="the array of a .npz holding several")
    t.add_argument("--fps", type=_positive,
                   help="frames per second for images and flows (timestamps index / fps; "
                        "default: the frame index)")
    t.add_argument("--min-parallax", type=_nonnegative, default=1.0, metavar="PX",
                   help="least flow along A T (pixels) for a pixel to enter the scale ratio "
                        "(default 1)")
    t.add_argument("-o", "--output", help="poses file: .txt/.tum (TUM), .csv, .json "
                                          "(default: TUM on stdout)")
    t.add_argument("--format", choices=("tum", "csv", "json"),
                   help="output format (default: by the name, else TUM)")
    t.add_argument("--plot", metavar="FILE",
                   help="also draw T, Omega, sigma and scale over time and the path "
                        "(matplotlib; PNG, or the format of the name)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_cmd_trajectory)

    d = sub.add_parser("devices", help="the OpenCL devices and which one is used",
                       description="List the OpenCL devices and the one a default "
                                   "flowmotion.Context uses.")
    d.add_argument("--device", help="show which device this selection picks")
    d.set_defaults(func=_cmd_devices)
    return p


def _one_line(exc):
    text = str(exc).strip() or type(exc).__name__
    first = text.splitlines()[0]
    return first + (" [...]" if "\n" in text else "")


def main(argv=None) -> int:
    """Run the tool; returns the exit status (0 ok, 1 failed, 2 bad input)."""
    err = sys.stderr
    args = None

    def unchanged():
        """Where an output was being written: say that it was left alone."""
        if getattr(args, "output_started", False):
            return f"; {os.fspath(args.output)!r} was not written (an old file is unchanged)"
        return ""

    try:
        if argv is None:
            argv = sys.argv[1:]
        args = _parser().parse_args(_join_K([os.fspath(a) for a in argv]))
        return args.func(args, sys.stdout)
    except SystemExit as exc:  # --help, --version
        return exc.code if isinstance(exc.code, int) else 0
    except KeyboardInterrupt:
        err.write(f"{_PROG}: interrupted{unchanged()}\n")
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # one line, never a traceback
        if os.environ.get("FLOWMOTION_DEBUG"):
            raise
        if isinstance(exc, Failure):
            status, text = exc.status, str(exc)
        elif isinstance(exc, UsageError):
            status, text = 2, str(exc)
        elif isinstance(exc, OSError):
            status = 2
            output = os.fspath(args.output) if getattr(args, "output_started", False) else None
            if output is not None and exc.filename in (None, output):
                text = f"cannot write {output!r}: {_os_text(exc)}"  # rows streaming into it
            elif exc.filename:
                text = f"{exc.filename!r}: {_os_text(exc)}"
            else:
                text = _os_text(exc)
        elif isinstance(exc, MemoryError):
            status, text = 1, "not enough memory" + (f" ({exc})" if str(exc) else "")
        elif isinstance(exc, (ValueError, ImportError, TypeError)):
            status = 2  # bad arguments or files (includes FormatError, InvalidArgumentError)
            text = _one_line(exc)
            if not isinstance(exc, (fio.FormatError, fio.MissingDependencyError,
                                    FlowmotionError)):
                text = f"{type(exc).__name__}: {text}"
        elif isinstance(exc, FlowmotionError):
            status, text = 1, _one_line(exc)  # degenerate flow, no device, OpenCL
        else:
            status, text = 1, f"{type(exc).__name__}: {_one_line(exc)}"
        err.write(f"{_PROG}: error: {_one_line(text)}{unchanged() if status else ''}\n")
        return status


if __name__ == "__main__":  # python -m flowmotion.cli
    sys.exit(main())
