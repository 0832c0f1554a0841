"""Camera calibration files: the intrinsic matrix K, the lens distortion and
the image size, read from the formats that calibration tools write.

:func:`read_calibration` recognises the format by content (not the name):

* **OpenCV FileStorage YAML** (``cv::FileStorage``, e.g. the files of
  OpenCV's ``calibration`` sample): ``camera_matrix`` and
  ``distortion_coefficients`` as ``!!opencv-matrix`` nodes (rows, cols,
  dt, data), ``image_width`` / ``image_height``.  PyYAML parses the file,
  with two adjustments for what OpenCV writes and YAML 1.1 does not allow:
  the first line ``%YAML:1.0`` (a colon where the YAML directive has a
  space) is turned into a comment of the same length, so that line and
  column numbers in errors stay right, and the tag ``!!opencv-matrix``
  (``tag:yaml.org,2002:opencv-matrix``, likewise ``opencv-nd-matrix``)
  gets a constructor that checks rows x cols (x channels of ``dt``)
  against the data and returns a float64 array.  The same keys are read
  from ROS ``camera_info`` YAML (plain rows/cols/data mappings, with
  ``distortion_model`` ``plumb_bob`` or ``rational_polynomial``), and the
  matrices of OpenCV's ``stereo_calib`` sample (``M1``/``D1``, ``M2``/
  ``D2``: ``camera`` 1 or 2).
* **Kalibr** ``camchain.yaml`` (``cam0``, ``cam1``, ... each with
  ``intrinsics: [fu, fv, pu, pv]``, ``distortion_coeffs``,
  ``resolution``) and EuRoC ``sensor.yaml`` (the same keys at the top,
  ``distortion_coefficients``): pinhole camera model, ``radtan`` /
  ``radial-tangential`` distortion.
* **JSON** (OpenCV FileStorage's JSON or hand-written): ``camera_matrix``
  as 3 rows of 3, 9 numbers, or a ``{rows, cols, data}`` object;
  ``distortion_coefficients`` as a list (flat or nested) or such an
  object; ``image_width`` / ``image_height`` (or ``width`` / ``height``)
  where given.  Python's ``json`` module parses it (OpenCV before 3.3 wrote
  numbers such as ``0.``, which JSON does not allow: re-save those files).
* **KITTI** ``calib_cam_to_cam.txt`` (raw data and scene flow): for camera
  ``xx`` in 00..03, rectified (the default: the images of the KITTI
  benchmarks and of the raw ``_sync`` sequences are rectified) K is the
  left 3 x 3 of ``P_rect_xx`` with no distortion and the size
  ``S_rect_xx``; with ``rectified=False``, ``K_xx``, ``D_xx`` (k1, k2, p1,
  p2, k3) and ``S_xx``.  KITTI odometry ``calib.txt``: K from ``P0`` ..
  ``P3``, no size given.
* **COLMAP** ``cameras.txt``: one line ``CAMERA_ID MODEL WIDTH HEIGHT
  PARAMS...`` per camera, models SIMPLE_PINHOLE (f, cx, cy), PINHOLE (fx,
  fy, cx, cy), SIMPLE_RADIAL (f, cx, cy, k), RADIAL (f, cx, cy, k1, k2),
  OPENCV (fx, fy, cx, cy, k1, k2, p1, p2) and FULL_OPENCV (... k3, k4, k5,
  k6).  COLMAP puts the centre of the top-left pixel at (0.5, 0.5) (its
  feature extractor adds 0.5 to VLFeat's keypoints), OpenCV and this
  library at (0, 0): the principal point is moved by -0.5 px in x and y.
  The fisheye and FOV models are refused.

The result is a :class:`Calibration`: K in OpenCV's convention (pixel
centres at integer coordinates, the top-left pixel's centre at (0, 0)),
the distortion coefficients in OpenCV's order (k1, k2, p1, p2, k3[, k4,
k5, k6[, s1, s2, s3, s4[, tau_x, tau_y]]]) with at least 5 entries (zeros
where the file has fewer), the image size where the file gives it, and
which file, format and camera it came from.  A file with several cameras
needs ``camera=`` unless all its cameras have the same intrinsics.

Errors: a malformed file raises :class:`flowmotion.io.FormatError` naming
the file and the problem (a key missing, a matrix of the wrong size, a
number that is not finite, fx or fy not positive, a skew K[0][1] != 0,
which the library's pinhole model does not have, a K whose last row is
not (0, 0, 1), an unsupported distortion model); a ``camera`` the file does
not hold, or a missing ``camera`` where the cameras differ, raises
``ValueError`` listing the cameras.  Files are read as the other readers
of :mod:`flowmotion.io` read: regular files only, at most 16 MiB.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np

from .io import FormatError, MissingDependencyError, _fspath, _open_regular, _read_exact

__all__ = ["Calibration", "read_calibration", "MAX_CALIBRATION_BYTES"]

MAX_CALIBRATION_BYTES = 16 << 20
_DIST_SIZES = (4, 5, 8, 12, 14)  # the lengths OpenCV's distortion vectors may have
_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
               "tau_x", "tau_y")


@dataclasses.dataclass(frozen=True, eq=False)
class Calibration:
    """Intrinsics of one camera read from a calibration file.

    ``K``: 3 x 3 float64 (read-only) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    in pixels, OpenCV's pixel convention.  ``dist``: OpenCV's distortion
    coefficients (k1, k2, p1, p2, k3, ...), at least 5.  ``width``,
    ``height``: the image size the calibration is for, or None where the
    file does not say.  ``source``: the file; ``format``: which kind of file
    (``opencv-yaml``, ``ros-yaml``, ``kalibr-yaml``, ``json``,
    ``kitti-cam-to-cam``, ``kitti-odometry``, ``colmap``); ``camera``: which
    camera of the file (None when it holds one without a name);
    ``model``: the file's name for the camera or distortion model, if any."""

    K: np.ndarray
    dist: tuple
    width: "int | None"
    height: "int | None"
    source: str
    format: str
    camera: "int | str | None" = None
    model: "str | None" = None

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is not zero."""
        return any(d != 0.0 for d in self.dist)

    def distortion_text(self) -> str:
        """The non-zero coefficients by name, e.g. ``k1=-0.37, k2=0.2``."""
        return ", ".join(f"{n}={d:.6g}" for n, d in zip(_DIST_NAMES, self.dist) if d != 0.0)

    def check_size(self, width: int, height: int, what: str = "the images are") -> None:
        """Raise ValueError when the file gives an image size and ``width``
        x ``height`` is another (K would be wrong for these images);
        ``what`` names them in the message ("the frames are")."""
        if self.width is None or self.height is None:
            return
        if (int(width), int(height)) != (self.width, self.height):
            raise ValueError(f"{self.source}: the calibration is for {self.width}x{self.height} "
                             f"images but {what} {width}x{height}; a calibration holds only "
                             f"at the image size it was made at (for resized images scale K "
                             f"and give it with --K)")

    def to_camera(self, ignore_distortion: bool = False):
        """The :class:`flowmotion.Camera` of K and the distortion
        coefficients (the library resamples a distorted camera's flow onto
        the pinhole model, see flowmotion.distortion). ``ignore_distortion``:
        K alone (for images or flow that are already undistorted with this
        K)."""
        from ._core import Camera

        dist = () if ignore_distortion else self.dist
        return Camera(self.fx, self.fy, self.cx, self.cy, dist=dist)

    def __repr__(self):
        size = f"{self.width}x{self.height}" if self.width is not None else "size unknown"
        cam = f", camera={self.camera!r}" if self.camera is not None else ""
        return (f"Calibration(fx={self.fx:.6g}, fy={self.fy:.6g}, cx={self.cx:.6g}, "
                f"cy={self.cy:.6g}, dist=({', '.join(f'{d:.6g}' for d in self.dist)}), {size}, "
                f"format={self.format!r}{cam}, source={self.source!r})")


# ---------------------------------------------------------------------------
# checks shared by every format
# ---------------------------------------------------------------------------
def _number(value, path, what):
    if isinstance(value, bool) or value is None:
        raise FormatError(path, f"{what}: expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FormatError(path, f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise FormatError(path, f"{what}: expected a finite number, got {value!r}")
    return x


def _numbers(values, path, what):
    """A flat list of finite floats from a list (nested lists flattened)."""
    out = []

    def walk(v):
        if isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        elif isinstance(v, np.ndarray):
            for x in v.ravel():
                out.append(_number(x, path, what))
        else:
            out.append(_number(v, path, what))
    walk(values)
    return out


def _size(value, path, what):
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise FormatError(path, f"{what}: expected a positive integer, got {value!r}")
    try:
        x = float(value)
    except ValueError:
        raise FormatError(path, f"{what}: expected a positive integer, got {value!r}") from None
    if not (math.isfinite(x) and x == int(x) and 1 <= x <= 2 ** 31 - 1):
        raise FormatError(path, f"{what}: expected a positive integer, got {value!r}")
    return int(x)


def _matrix_K(values, path, what):
    """K from 9 numbers (row-major), checked: finite, fx, fy > 0, no skew,
    lower-left zeros, K[2][2] = 1."""
    v = _numbers(values, path, what)
    if len(v) != 9:
        raise FormatError(path, f"{what}: expected 9 numbers (a 3 x 3 matrix), got {len(v)}")
    K = np.array(v, dtype=np.float64).reshape(3, 3)
    return _check_K(K, path, what)


def _check_K(K, path, what):
    fx, skew, cx = K[0]
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise FormatError(path, f"{what}: expected a camera matrix [[fx, 0, cx], [0, fy, cy], "
                                f"[0, 0, 1]], got rows {K.tolist()}")
    if skew != 0:
        raise FormatError(path, f"{what}: the skew K[0][1] = {skew:g} is not 0; flowmotion's "
                                f"pinhole camera (fx, fy, cx, cy) has no skew, so this "
                                f"calibration cannot be used as it is")
    if not (fx > 0 and K[1, 1] > 0):
        raise FormatError(path, f"{what}: the focal lengths must be positive, got fx = {fx:g}, "
                                f"fy = {K[1, 1]:g}")
    K = K.copy()
    K.setflags(write=False)
    return K


def _dist(values, path, what, allowed=_DIST_SIZES):
    v = _numbers(values, path, what) if values is not None else []
    if values is not None and len(v) not in allowed:
        raise FormatError(path, f"{what}: expected {', '.join(map(str, allowed))} distortion "
                                f"coefficients (OpenCV's k1, k2, p1, p2[, k3[, ...]]), got "
                                f"{len(v)}")
    return tuple(v + [0.0] * (5 - len(v)))


def _result(path, fmt, K, dist, width, height, camera=None, model=None):
    if (width is None) != (height is None):
        raise FormatError(path, "the image size is incomplete: width and height must both be "
                                "given")
    return Calibration(K=K, dist=tuple(float(d) for d in dist), width=width, height=height,
                       source=_fspath(path), format=fmt, camera=camera, model=model)


def _same(a, b):
    return (np.array_equal(a.K, b.K) and a.dist == b.dist and a.width == b.width
            and a.height == b.height)


def _choose(path, cameras, camera, match):
    """Pick one of ``cameras`` (an ordered dict id -> Calibration or a
    callable making it).  ``match(id, camera)`` says whether the requested
    ``camera`` names that id."""
    if not cameras:
        raise FormatError(path, "holds no camera")
    ids = list(cameras)
    if camera is None:
        if len(ids) == 1:
            return cameras[ids[0]]() if callable(cameras[ids[0]]) else cameras[ids[0]]
        try:
            built = [cameras[i]() if callable(cameras[i]) else cameras[i] for i in ids]
        except FormatError:
            built = None  # one of them cannot be used: the cameras differ
        if built is not None and all(_same(built[0], b) for b in built[1:]):
            return built[0]
        raise ValueError(f"{_fspath(path)}: holds {len(ids)} cameras with different "
                         f"intrinsics ({', '.join(map(str, ids))}); choose one with camera= "
                         f"(the command line's --camera)")
    for i in ids:
        if match(i, camera):
            c = cameras[i]
            return c() if callable(c) else c
    raise ValueError(f"{_fspath(path)}: has no camera {camera!r}; it holds "
                     f"{', '.join(map(str, ids))}")


def _digits_match(file_id, camera):
    """KITTI ids ('00', '2') against camera=2, '2', '02', 'P2', 'cam2'."""
    text = str(camera).strip()
    m = re.fullmatch(r"(?:P|cam|image_)?0*(\d+)", text, re.IGNORECASE)
    if isinstance(camera, bool) or m is None:
        return False
    return int(m.group(1)) == int(re.sub(r"\D", "", str(file_id)) or -1)


# ---------------------------------------------------------------------------
# YAML (OpenCV FileStorage, ROS, Kalibr) and JSON
# ---------------------------------------------------------------------------
def _yaml_loader():
    try:
        import yaml
    except ImportError as exc:
        raise MissingDependencyError(
            "reading YAML calibration files needs the package 'PyYAML', a dependency of "
            "flowmotion that is not installed (pip install pyyaml)", name="yaml") from exc

    class Loader(yaml.SafeLoader):
        """SafeLoader (no Python objects) plus OpenCV's matrix tags; a key
        given twice in one mapping is an error, not silently the last."""

    def construct_mapping(loader, node, deep=False):
        loader.flatten_mapping(node)
        out = {}
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=deep)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    None, None, "a mapping key that is not a plain value", key_node.start_mark)
            if key in out:
                raise yaml.constructor.ConstructorError(
                    None, None, f"the key {key!r} appears twice in one mapping",
                    key_node.start_mark)
            out[key] = loader.construct_object(value_node, deep=deep)
        return out

    def construct_opencv_matrix(loader, node):
        if not isinstance(node, yaml.MappingNode):
            raise yaml.constructor.ConstructorError(
                None, None, "an !!opencv-matrix must be a mapping (rows, cols, dt, data)",
                node.start_mark)
        fields = construct_mapping(loader, node, deep=True)
        return _OpenCVMatrix(fields, node.start_mark)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    for tag in ("opencv-matrix", "opencv-nd-matrix"):
        Loader.add_constructor("tag:yaml.org,2002:" + tag, construct_opencv_matrix)
    return yaml, Loader


class _OpenCVMatrix(dict):
    """The fields of an !!opencv-matrix node, checked later by _matrix()."""

    def __init__(self, fields, mark=None):
        super().__init__(fields)
        self.mark = mark


_DT = re.compile(r"^(\d*)([ucswifdh])$")


def _matrix(value, path, what):
    """Numbers and (rows, cols) of a matrix value: an OpenCV/ROS mapping
    {rows, cols, dt, data} (or OpenCV JSON's {type_id, rows, cols, dt,
    data}, or {sizes, dt, data} of an nd-matrix), a nested list or a flat
    list.  Returns (flat list of floats, (rows, cols) or None)."""
    if isinstance(value, dict):
        where = f" (line {value.mark.line + 1})" if getattr(value, "mark", None) else ""
        if "data" not in value:
            raise FormatError(path, f"{what}{where}: a matrix needs 'data' (and 'rows', "
                                    f"'cols'); found keys {', '.join(map(str, value))}")
        data = value["data"]
        if not isinstance(data, (list, tuple)):
            raise FormatError(path, f"{what}{where}: 'data' must be a list of numbers, got "
                                    f"{data!r}")
        nums = _numbers(data, path, what + where)
        channels = 1
        if "dt" in value:
            m = _DT.match(str(value["dt"]))
            if not m:
                raise FormatError(path, f"{what}{where}: unknown element type dt: "
                                        f"{value['dt']!r} (expected e.g. d, f, i)")
            channels = int(m.group(1) or 1)
        if "sizes" in value:
            sizes = [_size(s, path, f"{what}{where} sizes") for s in _numbers(
                value["sizes"], path, what)]
            shape = (sizes[0], int(np.prod(sizes[1:])) if len(sizes) > 1 else 1)
        elif "rows" in value and "cols" in value:
            shape = (_size(value["rows"], path, f"{what}{where} rows"),
                     _size(value["cols"], path, f"{what}{where} cols"))
        else:
            raise FormatError(path, f"{what}{where}: a matrix needs 'rows' and 'cols'")
        expected = shape[0] * shape[1] * channels
        if len(nums) != expected:
            raise FormatError(path, f"{what}{where}: {shape[0]} x {shape[1]}"
                                    f"{f' x {channels} channels' if channels > 1 else ''} "
                                    f"needs {expected} numbers, 'data' has {len(nums)}")
        return nums, (shape[0], shape[1] * channels)
    if isinstance(value, (list, tuple)):
        nums = _numbers(value, path, what)
        if value and all(isinstance(r, (list, tuple)) for r in value):
            lengths = {len(r) for r in value}
            if len(lengths) != 1:
                raise FormatError(path, f"{what}: the rows have different lengths "
                                        f"{sorted(lengths)}")
            return nums, (len(value), lengths.pop())
        return nums, None
    raise FormatError(path, f"{what}: expected a matrix (a list of numbers or a mapping with "
                            f"rows, cols and data), got {value!r}")


def _K_of(value, path, what):
    nums, shape = _matrix(value, path, what)
    if shape is not None and shape != (3, 3):
        raise FormatError(path, f"{what}: expected a 3 x 3 matrix, got {shape[0]} x {shape[1]}")
    return _matrix_K(nums, path, what)


def _dist_of(value, path, what):
    if value is None:
        return _dist(None, path, what)
    nums, shape = _matrix(value, path, what)
    if shape is not None and 1 not in shape:
        raise FormatError(path, f"{what}: expected a vector (1 x N or N x 1), got {shape[0]} x "
                                f"{shape[1]}")
    return _dist(nums, path, what)


_K_KEYS = ("camera_matrix", "cameraMatrix", "K", "intrinsic_matrix")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "distortion_coeffs", "D")
_OK_MODELS = {None, "plumb_bob", "rational_polynomial", "radtan", "radial-tangential", "none",
              "opencv", "pinhole"}
_FISHEYE = {"equidistant", "equi", "fisheye", "kannala_brandt", "fov", "omni", "ds", "eucm"}


def _get(doc, keys):
    found = [k for k in keys if k in doc]
    return (found[0], doc[found[0]]) if found else (None, None)


def _model_check(path, name, value, what):
    if value is None:
        return None
    text = str(value).strip()
    low = text.lower()
    if low in _FISHEYE:
        raise FormatError(path, f"{what} {text!r} is a fisheye/wide-angle model, not OpenCV's "
                                f"pinhole distortion (k1, k2, p1, p2, k3): not supported")
    if low not in _OK_MODELS:
        raise FormatError(path, f"{what} {text!r} is not supported; expected {name}")
    return text


def _image_size(doc, path):
    for wk, hk in (("image_width", "image_height"), ("width", "height"),
                   ("imageWidth", "imageHeight")):
        if wk in doc or hk in doc:
            if wk not in doc or hk not in doc:
                raise FormatError(path, f"the image size is incomplete: '{wk}' and '{hk}' must "
                                        f"both be given")
            return _size(doc[wk], path, wk), _size(doc[hk], path, hk)
    for key in ("image_size", "imageSize", "resolution"):
        if key in doc:
            v = _numbers(doc[key], path, key)
            if len(v) != 2:
                raise FormatError(path, f"{key}: expected [width, height], got {doc[key]!r}")
            return _size(v[0], path, key), _size(v[1], path, key)
    return None, None


def _single(doc, path, fmt, camera_id=None):
    """One camera from a mapping: OpenCV/ROS keys, or Kalibr's."""
    width, height = _image_size(doc, path)
    if "intrinsics" in doc:  # Kalibr camchain / EuRoC sensor.yaml
        cam_model = _model_check(path, "pinhole", doc.get("camera_model"), "camera_model")
        v = _numbers(doc["intrinsics"], path, "intrinsics")
        if len(v) != 4:
            raise FormatError(path, f"intrinsics: expected [fu, fv, pu, pv], got {len(v)} "
                                    f"numbers")
        K = _check_K(np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1]], dtype=float), path,
                     "intrinsics")
        dkey, dval = _get(doc, _D_KEYS)
        model = _model_check(path, "radtan (radial-tangential) or none",
                             doc.get("distortion_model"), "distortion_model")
        if dval is not None and model not in ("none",):
            dist = _dist(dval, path, dkey, allowed=(4, 5))
        else:
            dist = _dist(None, path, "distortion")
        return _result(path, "kalibr-yaml" if fmt != "json" else fmt, K, dist, width, height,
                       camera_id, model or cam_model)
    kkey, kval = _get(doc, _K_KEYS)
    if kkey is None:
        return None
    K = _K_of(kval, path, kkey)
    dkey, dval = _get(doc, _D_KEYS)
    model = _model_check(path, "plumb_bob or rational_polynomial", doc.get("distortion_model"),
                         "distortion_model")
    dist = _dist_of(dval, path, dkey or "distortion_coefficients")
    if fmt == "yaml":
        fmt = "ros-yaml" if ("distortion_model" in doc or "camera_name" in doc) else \
            "opencv-yaml"
    return _result(path, fmt, K, dist, width, height, camera_id, model)


def _from_mapping(doc, path, fmt, camera):
    if not isinstance(doc, dict):
        raise FormatError(path, f"expected a mapping of keys (camera_matrix, ...) at the top, "
                                f"got {type(doc).__name__}")
    cams = {k: v for k, v in doc.items() if isinstance(k, str) and re.fullmatch(r"cam\d+", k)
            and isinstance(v, dict)}
    if cams and not any(k in doc for k in _K_KEYS + ("intrinsics",)):
        built = {k: (lambda k=k: _single(cams[k], path, fmt, k) or _missing(cams[k], path, k))
                 for k in sorted(cams, key=lambda k: int(k[3:]))}
        return _choose(path, built, camera, _digits_match)
    if "M1" in doc and not any(k in doc for k in _K_KEYS):  # OpenCV stereo_calib intrinsics.yml
        built = {}
        for i in (1, 2):
            if f"M{i}" in doc:
                built[i] = (lambda i=i: _result(
                    path, "opencv-yaml" if fmt == "yaml" else fmt,
                    _K_of(doc[f"M{i}"], path, f"M{i}"),
                    _dist_of(doc.get(f"D{i}"), path, f"D{i}"), *_image_size(doc, path), i))
        return _choose(path, built, camera, _digits_match)
    result = _single(doc, path, fmt)
    if result is None:
        _missing(doc, path, None)
    if camera is not None:
        raise ValueError(f"{_fspath(path)}: holds one camera (no camera names); --camera / "
                         f"camera= {camera!r} does not apply")
    return result


def _missing(doc, path, name):
    keys = ", ".join(map(str, list(doc)[:12])) or "none"
    where = f"camera {name!r}: " if name else ""
    raise FormatError(path, f"{where}no camera matrix: expected a key camera_matrix (OpenCV, "
                            f"ROS), K, intrinsics (Kalibr, EuRoC), cam0, cam1, ... (Kalibr) or "
                            f"M1, M2 (OpenCV stereo); found {keys}")


def _parse_yaml(text, path):
    yaml, Loader = _yaml_loader()
    directive = re.match(r"%YAML:(\d+\.\d+)", text)
    if directive:
        # OpenCV writes '%YAML:1.0', which YAML's directive syntax ('%YAML 1.1')
        # refuses; a comment of the same length keeps the line/column numbers
        text = "#" + text[1:]
    try:
        docs = list(yaml.load_all(text, Loader=Loader))
    except yaml.YAMLError as exc:
        raise FormatError(path, "not valid YAML: " + _yaml_text(exc)) from None
    except RecursionError:
        raise FormatError(path, "not usable YAML: nested too deeply") from None
    docs = [d for d in docs if d is not None]
    if len(docs) != 1:
        raise FormatError(path, f"expected one YAML document, found {len(docs)}")
    return docs[0]


def _yaml_text(exc):
    """A PyYAML error in one line: where, what, and the context's start."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if problem is None:
        return " ".join(str(exc).split())
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    context = getattr(exc, "context", None)
    cmark = getattr(exc, "context_mark", None)
    if context:
        context = f" ({context}{f' at line {cmark.line + 1}' if cmark is not None else ''})"
    return where + " ".join(str(problem).split()) + (context or "")


def _parse_json(text, path):
    def pairs(items):
        out = {}
        for k, v in items:
            if k in out:
                raise FormatError(path, f"not usable JSON: the key {k!r} appears twice in one "
                                        f"object")
            out[k] = v
        return out

    try:
        return json.loads(text, object_pairs_hook=pairs,
                          parse_constant=lambda c: _bad_constant(path, c))
    except json.JSONDecodeError as exc:
        hint = ""
        if re.search(r"\d\.(?![\d])", text):
            hint = (" (numbers such as '0.' with nothing after the point are not JSON; OpenCV "
                    "before 3.3 wrote them: re-save the file, or as YAML)")
        raise FormatError(path, f"not valid JSON: {exc}{hint}") from None
    except RecursionError:
        raise FormatError(path, "not usable JSON: nested too deeply") from None


def _bad_constant(path, c):
    raise FormatError(path, f"not usable JSON: {c} is not a finite number")


# ---------------------------------------------------------------------------
# KITTI
# ---------------------------------------------------------------------------
def _kitti_lines(text, path):
    entries = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise FormatError(path, f"line {n}: expected 'NAME: numbers' (KITTI calibration), "
                                    f"got {line.strip()[:60]!r}")
        if key in entries:
            raise FormatError(path, f"line {n}: {key} appears twice")
        entries[key] = (n, rest.strip())
    return entries


def _kitti_numbers(entries, key, count, path):
    n, rest = entries[key]
    try:
        v = [float(t) for t in rest.split()]
    except ValueError:
        raise FormatError(path, f"line {n}: {key}: expected {count} numbers, got "
                                f"{rest[:60]!r}") from None
    if len(v) != count:
        raise FormatError(path, f"line {n}: {key}: expected {count} numbers, got {len(v)}")
    if not all(math.isfinite(x) for x in v):
        raise FormatError(path, f"line {n}: {key}: the numbers must be finite")
    return v, f"line {n}: {key}"


def _kitti_P(entries, key, path):
    v, what = _kitti_numbers(entries, key, 12, path)
    P = np.array(v).reshape(3, 4)
    return _check_K(P[:, :3].copy(), path, what + " (its left 3 x 3 as K)")


def _kitti_cam_to_cam(entries, path, camera, rectified):
    ids = sorted({m.group(1) for k in entries
                  for m in [re.fullmatch(r"(?:P_rect|K)_(\d\d)", k)] if m})

    def make(i):
        if rectified:
            key = f"P_rect_{i}"
            if key not in entries:
                raise FormatError(path, f"camera {i}: no {key} (rectified); use rectified=False "
                                        f"(--unrectified) for K_{i}, D_{i}")
            K = _kitti_P(entries, key, path)
            size_key, dist = f"S_rect_{i}", _dist(None, path, "")
        else:
            key = f"K_{i}"
            if key not in entries:
                raise FormatError(path, f"camera {i}: no {key} (unrectified)")
            v, what = _kitti_numbers(entries, key, 9, path)
            K = _matrix_K(v, path, what)
            dist = _dist(_kitti_numbers(entries, f"D_{i}", 5, path)[0], path, f"D_{i}") \
                if f"D_{i}" in entries else _dist(None, path, "")
            size_key = f"S_{i}"
        width = height = None
        if size_key in entries:
            (w, h), what = _kitti_numbers(entries, size_key, 2, path)
            width, height = _size(w, path, what), _size(h, path, what)
        return _result(path, "kitti-cam-to-cam", K, dist, width, height, int(i),
                       "rectified" if rectified else "unrectified")
    return _choose(path, {i: (lambda i=i: make(i)) for i in ids}, camera, _digits_match)


def _kitti_odometry(entries, path, camera):
    ids = sorted(k for k in entries if re.fullmatch(r"P\d", k))
    return _choose(path, {k[1:]: (lambda k=k: _result(path, "kitti-odometry",
                                                      _kitti_P(entries, k, path),
                                                      _dist(None, path, ""), None, None,
                                                      int(k[1:])))
                          for k in ids}, camera, _digits_match)


# ---------------------------------------------------------------------------
# COLMAP cameras.txt
# ---------------------------------------------------------------------------
# model -> (parameter names, how K and the OpenCV distortion follow from them)
_COLMAP = {
    "SIMPLE_PINHOLE": ("f cx cy", lambda p: ((p[0], p[0], p[1], p[2]), ())),
    "PINHOLE": ("fx fy cx cy", lambda p: ((p[0], p[1], p[2], p[3]), ())),
    "SIMPLE_RADIAL": ("f cx cy k", lambda p: ((p[0], p[0], p[1], p[2]), (p[3], 0, 0, 0, 0))),
    "RADIAL": ("f cx cy k1 k2", lambda p: ((p[0], p[0], p[1], p[2]), (p[3], p[4], 0, 0, 0))),
    "OPENCV": ("fx fy cx cy k1 k2 p1 p2",
               lambda p: ((p[0], p[1], p[2], p[3]), (p[4], p[5], p[6], p[7], 0))),
    "FULL_OPENCV": ("fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6",
                    lambda p: ((p[0], p[1], p[2], p[3]), tuple(p[4:12]))),
}
_COLMAP_REFUSED = ("OPENCV_FISHEYE", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE",
                   "THIN_PRISM_FISHEYE", "RAD_TAN_THIN_PRISM_FISHEYE", "FOV")
_COLMAP_LINE = re.compile(r"^\s*\d+\s+[A-Z][A-Z_]*\s+\d+\s+\d+(\s+\S+)*\s*$")


def _colmap(text, path, camera):
    cams = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = line.split()
        if len(tokens) < 4 or not tokens[0].isdigit():
            raise FormatError(path, f"line {n}: expected 'CAMERA_ID MODEL WIDTH HEIGHT "
                                    f"PARAMS...' (COLMAP cameras.txt), got {line.strip()[:60]!r}")
        cid, model = int(tokens[0]), tokens[1]
        if cid in cams:
            raise FormatError(path, f"line {n}: camera {cid} appears twice")
        if model in _COLMAP_REFUSED:
            def refuse(n=n, model=model, cid=cid):
                raise FormatError(path, f"line {n}: camera {cid} uses COLMAP's {model} model, "
                                        f"a fisheye/FOV model that is not OpenCV's pinhole "
                                        f"distortion: not supported")
            cams[cid] = refuse
            continue
        if model not in _COLMAP:
            raise FormatError(path, f"line {n}: unknown COLMAP camera model {model!r}; "
                                    f"supported: {', '.join(_COLMAP)}")
        names, convert = _COLMAP[model]
        names = names.split()
        if len(tokens) != 4 + len(names):
            raise FormatError(path, f"line {n}: the {model} model has {len(names)} parameters "
                                    f"({', '.join(names)}), the line gives {len(tokens) - 4}")
        width = _size(tokens[2], path, f"line {n}: WIDTH")
        height = _size(tokens[3], path, f"line {n}: HEIGHT")
        try:
            params = [float(t) for t in tokens[4:]]
        except ValueError:
            raise FormatError(path, f"line {n}: the parameters must be numbers, got "
                                    f"{' '.join(tokens[4:])[:60]!r}") from None
        if not all(math.isfinite(p) for p in params):
            raise FormatError(path, f"line {n}: the parameters must be finite")
        (fx, fy, cx, cy), dist = convert(params)
        # COLMAP: top-left pixel centre at (0.5, 0.5); OpenCV and flowmotion: at (0, 0)
        K = _check_K(np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]]), path,
                     f"line {n}: camera {cid}")
        cams[cid] = _result(path, "colmap", K, _dist(list(dist) or None, path,
                                                     f"line {n}"),
                            width, height, cid, model)
    if not cams:
        raise FormatError(path, "holds no camera line (COLMAP cameras.txt: 'CAMERA_ID MODEL "
                                "WIDTH HEIGHT PARAMS...')")

    def match(cid, wanted):
        if isinstance(wanted, bool):
            return False
        try:
            return int(str(wanted).strip()) == cid
        except ValueError:
            return False
    return _choose(path, cams, camera, match)


# ---------------------------------------------------------------------------
# the reader
# ---------------------------------------------------------------------------
def _read_text(path):
    f, size = _open_regular(path)
    with f:
        if size > MAX_CALIBRATION_BYTES:
            raise FormatError(path, f"file is {size} bytes, more than a calibration file can "
                                    f"need ({MAX_CALIBRATION_BYTES}): refused")
        data = _read_exact(f, size, path)
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(path, f"not a text file (not UTF-8 at byte {exc.start})") from None
    if "\0" in text:
        raise FormatError(path, "not a text file (holds NUL bytes)")
    return text


def _first_line(text):
    for line in text.splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            return line
    return ""


def read_calibration(path, camera=None, rectified: bool = True) -> Calibration:
    """Read the intrinsics of one camera from a calibration file (OpenCV
    YAML or JSON, ROS, Kalibr, KITTI ``calib_cam_to_cam.txt`` or
    ``calib.txt``, COLMAP ``cameras.txt``), recognised by content; see the
    module's notes.  ``camera`` selects one camera of a file that holds
    several (KITTI: 0..3 or '02'; COLMAP: the CAMERA_ID; Kalibr: 'cam1' or
    1; OpenCV stereo: 1 or 2).  ``rectified`` (KITTI ``calib_cam_to_cam``
    only): the rectified camera P_rect_xx (default) or the raw K_xx, D_xx."""
    text = _read_text(path)
    stripped = text.lstrip()
    if not stripped:
        raise FormatError(path, "is empty")
    if stripped.startswith("{"):
        return _from_mapping(_parse_json(text, path), path, "json", camera)
    if stripped.startswith("%YAML"):
        return _from_mapping(_parse_yaml(text, path), path, "yaml", camera)
    first = _first_line(text)
    if re.match(r"\s*(calib_time|corner_dist|[SKDRT]_\d\d|[SRP]_rect_\d\d)\s*:", first):
        entries = _kitti_lines(text, path)
        if not any(re.fullmatch(r"(?:P_rect|K)_\d\d", k) for k in entries):
            raise FormatError(path, "KITTI calib_cam_to_cam.txt without any P_rect_xx or K_xx")
        return _kitti_cam_to_cam(entries, path, camera, rectified)
    if re.match(r"\s*P\d\s*:", first):
        return _kitti_odometry(_kitti_lines(text, path), path, camera)
    if _COLMAP_LINE.match(first) or "# Camera list with one line of data per camera" in text:
        return _colmap(text, path, camera)
    return _from_mapping(_parse_yaml(text, path), path, "yaml", camera)
