"""Motion estimation over many flow fields (or frame pairs) on Dask.

Datasets of millions of frames outgrow one machine. This module maps the
library's estimators over a ``dask.array`` or ``dask.bag`` and returns one
pandas DataFrame row per field, in input order:

>>> from dask.distributed import Client
>>> import dask.array as da, flowmotion, flowmotion.distributed as fmd
>>> client = Client("scheduler:8786")                  # or LocalCluster()
>>> flows = da.from_zarr("flows.zarr")                 # (N, H, W, 2), chunked along N
>>> df = fmd.estimate(flows, flowmotion.Camera(554.3, 554.3, 319.5, 239.5),
...                   method="subspace-whitened")
>>> df[["T_x", "T_y", "T_z", "omega_x", "omega_y", "omega_z"]]

Each task is one chunk (array) or partition (bag) of fields, estimated with
``Plan.estimate_many``. Every worker process keeps one flowmotion Context and
one Plan per set of plan parameters (size, camera, options) in a
process-local cache, created by its first task and reused by every later task
on that worker (``worker_stats`` reports what a worker created); tasks on the
same worker share the plan one at a time (it is locked), so run workers with
one thread each and let PoCL use the cores (``LocalCluster(n_workers=...,
threads_per_worker=1)``).

Inputs:

* a dask array (N, H, W, 2) of flow fields (chunks along the first axis
  only; other axes are rechunked to whole fields), or a numpy array, which is
  split into chunks of ``chunk`` fields;
* a dask bag whose items are (H, W, 2) flow fields;
* ``pairs=True``: a dask array (N, 2, H, W) or a bag of (frame0, frame1)
  grey frames; the flow of each pair comes from
  ``flowmotion.flow.horn_schunck`` on the worker's context (options in
  ``flow_options``) and is then estimated. Consecutive frames of a video
  ``v`` (N + 1, H, W) make pairs with ``da.stack([v[:-1], v[1:]], axis=1)``;
* ``layout="n2hw"`` (and ``order="vu"``): (N, 2, H, W) arrays or bags of
  (2, H, W) fields, as in ``Plan.estimate_many``;
* **file paths**, so that every worker reads its own data and the client
  ships only names: a list of flow files (``.flo``, KITTI ``.png``,
  ``.npy`` / ``.npz`` holding one (H, W, 2) array), a folder (its files of
  those suffixes) or a glob pattern (both sorted by name, digit runs as
  numbers: ``frame_9`` before ``frame_10``); with ``pairs=True``, a folder,
  pattern or list of frame images (consecutive frames make the pairs) or a
  list of ``(frame0, frame1)`` paths, the flow by Horn-Schunck on the
  worker. The client reads the first flow file (or the first frame's
  header) for the fields' size, unless ``size=(width, height)`` is given;
  the rows carry the ``path`` (or ``frame0``, ``frame1``) column;
* ``pairs=True`` with a video file or a list of them (by suffix: .mp4,
  .mkv, .avi, ...): one task per video, which decodes it on its worker
  (flowmotion.frames.video_frames, PyAV) one frame at a time and
  estimates the Horn-Schunck flow of each consecutive pair, at most 8
  fields held at a time; the rows carry ``video``, ``frame0`` / ``frame1``
  (frame indices) and ``time0`` / ``time1`` (seconds), the index runs over
  all videos. A video is decoded in order by one worker: give several
  videos to use several workers. The client reads the first video's header
  for the size unless ``size=`` is given.

``masks`` (optional, arrays only): a dask or numpy array (N, H, W), non-zero =
use the pixel; ``mask``: one (H, W) mask, or a mask image's path, for every
field (shipped once to each worker). ``robust``: "cauchy", "huber" or
"tukey" (general-motion methods), the ``inliers`` column counting the pixels
of weight >= 0.5. ``errors="raise"`` (default) raises a failure naming its
field (of several, the one whose task fails first; a file that cannot be
read: :class:`InputError`, naming the file and the original error);
``errors="record"`` puts NaN in that row and the message in the ``error``
column and goes on (a missing or corrupt file is recorded for its own row
only).

Optional dependencies: ``dask[distributed]`` (dask, distributed) and pandas;
this module imports them when it is used and says what is missing.
"""
from __future__ import annotations

import glob
import os
import re
import threading
from collections import OrderedDict

import numpy as np

from . import errors
from ._core import _auto_robust_message, DEFAULT_METHOD, METHODS, Camera, Context

__all__ = ["estimate", "worker_stats", "COLUMNS", "InputError", "FLOW_SUFFIXES",
           "FRAME_SUFFIXES"]

#: The DataFrame's columns (besides the index ``field``, the input position).
COLUMNS = ("method", "T_x", "T_y", "T_z", "omega_x", "omega_y", "omega_z", "condition",
           "residual", "n_valid", "iterations", "flags", "converged", "n_constraints",
           "sigma_n", "eig_0", "eig_1", "eig_2", "inliers", "model", "T_sigma_deg",
           "sigma_px", "error")

_PLAN_CACHE_SIZE = 8


def _require(*names):
    """Import the optional dependencies, or say which to install."""
    mods = []
    for name in names:
        try:
            mods.append(__import__(name, fromlist=["_"]))
        except ImportError:
            raise ImportError(
                f"flowmotion.distributed needs the optional package {name.split('.')[0]!r}: "
                "pip install 'dask[distributed]' pandas") from None
    return mods


# -- the worker side: one context and one plan per parameter set per process --
class _WorkerState:
    """Process-local: every Dask worker process has its own (module globals
    are per process). Created lazily by the first task."""

    def __init__(self):
        self.lock = threading.Lock()
        self.pid = os.getpid()
        self.contexts = {}                 # device -> Context
        self.plans = OrderedDict()         # key -> Plan
        self.contexts_created = 0
        self.plans_created = 0
        self.tasks = 0
        self.fields = 0

    def context(self, device):
        with self.lock:
            ctx = self.contexts.get(device)
            if ctx is None or ctx._ptr is None:
                ctx = Context(device)
                self.contexts[device] = ctx
                self.contexts_created += 1
            return ctx

    def plan(self, key):
        device, width, height, cam, options = key
        ctx = self.context(device)
        with self.lock:
            plan = self.plans.get(key)
            if plan is not None and plan._ptr is not None:
                self.plans.move_to_end(key)
                return plan
            plan = ctx.plan(width, height, Camera(*cam), **dict(options))
            self.plans[key] = plan
            self.plans_created += 1
            while len(self.plans) > _PLAN_CACHE_SIZE:
                # only drop the reference: a task on another thread of this
                # worker may still be inside the plan (it frees it when done)
                self.plans.popitem(last=False)
            return plan


_state = None
_state_lock = threading.Lock()


def _worker():
    global _state
    with _state_lock:
        if _state is None or _state.pid != os.getpid():   # a forked child starts afresh
            _state = _WorkerState()
        return _state


def worker_stats() -> dict:
    """What this process's cache holds and has created: pid, contexts_created,
    plans_created, plans (their keys), tasks and fields processed. Run it on
    every worker with ``client.run(flowmotion.distributed.worker_stats)``."""
    st = _worker()
    with st.lock:
        return {"pid": st.pid, "contexts_created": st.contexts_created,
                "plans_created": st.plans_created, "tasks": st.tasks, "fields": st.fields,
                "plans": [(k[1], k[2], k[3], k[4]) for k in st.plans]}


def _row(motion, method):
    return {"method": method, "T_x": motion.T[0], "T_y": motion.T[1], "T_z": motion.T[2],
            "omega_x": motion.omega[0], "omega_y": motion.omega[1], "omega_z": motion.omega[2],
            "condition": motion.condition, "residual": motion.residual,
            "n_valid": motion.n_valid, "iterations": motion.iterations, "flags": motion.flags,
            "converged": motion.converged, "n_constraints": motion.n_constraints,
            "sigma_n": motion.sigma_n, "eig_0": motion.eigenvalues[0],
            "eig_1": motion.eigenvalues[1], "eig_2": motion.eigenvalues[2], "error": None,
            "inliers": (-1 if motion.weights is None
                        else int(np.count_nonzero(motion.weights >= 0.5))),
            "model": motion.model, "T_sigma_deg": motion.T_sigma_deg,
            "sigma_px": motion.sigma_px}


def _error_row(method, exc):
    row = {c: np.nan for c in COLUMNS}
    row.update(method=method, n_valid=-1, iterations=-1, flags=0, converged=False,
               n_constraints=-1, inliers=-1, model=None,
               error=f"{type(exc).__name__}: {exc}")
    return row


class InputError(Exception):
    """A file of the input could not be read (missing, unreadable, corrupt,
    or of another size than the first), raised with ``errors="raise"``.
    The message names the field, the file and the original exception
    (whose own class may not survive the trip from the worker); ``field``
    is the input position and ``path`` the file."""

    def __init__(self, message, field=None, path=None):
        super().__init__(message)
        self.field, self.path = field, path

    def __reduce__(self):
        return (type(self), (self.args[0] if self.args else "", self.field, self.path))


def _estimate_fields(flows, masks, key, method, errors_mode, where, *, mask=None, robust=None,
                     layout="nhw2", order="uv"):
    """Estimate a block (n, H, W, 2) on this worker's plan: a list of rows.
    A failing field is raised, its message naming the field (where(i) says
    which input position block field i is), or recorded, and the fields
    after it are still estimated."""
    plan = _worker().plan(key)
    rows, i, n = [], 0, flows.shape[0]
    while i < n:
        try:
            done = plan.estimate_many(flows[i:], method=method,
                                      masks=None if masks is None else masks[i:], mask=mask,
                                      robust=robust, layout=layout, order=order)
            rows.extend(_row(m, method) for m in done)
            break
        except errors.FlowmotionError as exc:
            completed = getattr(exc, "completed", None)
            index = getattr(exc, "index", None)
            if completed is None or index is None:
                raise
            if errors_mode == "raise":
                exc.args = (f"{where(i + index)}: {exc.args[0] if exc.args else exc}",) + \
                    tuple(exc.args[1:])
                raise
            rows.extend(_row(m, method) for m in completed)
            rows.append(_error_row(method, exc))
            i += index + 1
    return rows


def _flows_from_pairs(pairs, shape, flow_options, device):
    """Horn & Schunck flow of each (frame0, frame1) on the worker's context."""
    from . import flow as fmflow
    ctx = _worker().context(device)
    flows = [fmflow.horn_schunck(f0, f1, context=ctx, **flow_options) for f0, f1 in pairs]
    return np.stack(flows) if flows else np.empty((0,) + shape, np.float32)


def _frame(rows, columns, start, n):
    import pandas as pd
    df = pd.DataFrame.from_records(rows, columns=columns)
    if start is not None:
        df.index = pd.RangeIndex(start, start + n, name="field")
    return df


def _task(block, masks, key, method, errors_mode, pairs, flow_options, start, part,
          mask=None, robust=None, layout="nhw2", order="uv"):
    """One Dask task: a chunk of fields (or pairs) -> a pandas DataFrame
    indexed by input position (start + i; for a bag partition, start is None
    and the client sets the index)."""
    st = _worker()
    planar = layout.lstrip("n") == "2hw"
    shape = (2, key[2], key[1]) if planar else (key[2], key[1], 2)
    if start is not None:
        def where(i):
            return f"field {start + i} of the input"
    else:
        def where(i):
            return f"item {i} of bag partition {part}"
    if pairs:
        block = _flows_from_pairs(block, (key[2], key[1], 2), flow_options, key[0])
        layout, order, shape = "nhw2", "uv", (key[2], key[1], 2)
    elif isinstance(block, list):
        items = [np.asarray(f) for f in block]
        for i, f in enumerate(items):
            if f.shape != shape:
                raise errors.InvalidArgumentError(
                    f"flow fields must have shape {shape} like the first one; {where(i)} has "
                    f"shape {f.shape}", code=3)
        block = np.stack(items) if items else np.empty((0,) + shape, np.float32)
    else:
        block = np.asarray(block)
    n = block.shape[0]
    if n and (block.ndim != 4 or block.shape[1:] != shape):
        raise errors.InvalidArgumentError(
            f"flow fields must have shape {shape} like the first one; {where(0)} starts a "
            f"chunk of shape {tuple(block.shape)}", code=3)
    rows = _estimate_fields(block, masks, key, method, errors_mode, where, mask=mask,
                            robust=robust, layout=layout, order=order) if n else []
    with st.lock:
        st.tasks += 1
        st.fields += n
    return _frame(rows, list(COLUMNS), start, n)


# -- file inputs: each worker reads its own files ------------------------------
FLOW_SUFFIXES = (".flo", ".png", ".npy", ".npz")
FRAME_SUFFIXES = (".png", ".pgm", ".ppm", ".pnm", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp",
                  ".webp")


def _load_numpy_flow(path):
    """An (H, W, 2) real array from a .npy file or a one-array .npz, without
    pickle, its header (shape, dtype, the pixel limit, the data size) checked
    before the data is read; float32 with NaN where the vector is unknown
    (as flowmotion.io.read_flow). Used until io.read_flow reads NumPy files."""
    import zipfile
    from numpy.lib import format as npformat

    from . import io as fio

    def one_array(fp, size, where):
        try:
            version = npformat.read_magic(fp)
            if version == (1, 0):
                shape, fortran, dtype = npformat.read_array_header_1_0(fp)
            elif version == (2, 0):
                shape, fortran, dtype = npformat.read_array_header_2_0(fp)
            else:
                raise ValueError(f"unsupported .npy version {version}")
        except ValueError as exc:
            raise fio.FormatError(path, f"not a readable .npy{where}: {exc}") from None
        if len(shape) != 3 or shape[2] != 2 or dtype.kind not in "fiu":
            raise fio.FormatError(path, f"expected an (H, W, 2) array of real numbers{where}, "
                                        f"got shape {shape} dtype {dtype}")
        fio._check_pixels(path, shape[1], shape[0], ".npy")
        expected = fp.tell() + shape[0] * shape[1] * 2 * dtype.itemsize
        if size != expected:
            raise fio.FormatError(path, f"size mismatch{where}: the header's {shape} {dtype} "
                                        f"needs {expected} bytes, the data has {size}")
        order = "F" if fortran else "C"
        arr = np.empty(shape, dtype, order=order)
        view = memoryview(arr.reshape(-1, order="A")).cast("B")
        got = 0
        while got < len(view):
            k = fp.readinto(view[got:])
            if not k:
                raise fio.FormatError(path, f"truncated data{where}")
            got += k
        return arr

    f, size = fio._open_regular(path)
    with f:
        if f.read(6) == b"\x93NUMPY":
            f.seek(0)
            arr = one_array(f, size, "")
        else:
            f.seek(0)
            try:
                with zipfile.ZipFile(f) as z:
                    members = z.infolist()
                    if len(members) != 1 or not members[0].filename.endswith(".npy"):
                        raise fio.FormatError(path, "a .npz of flow must hold exactly one "
                                                    f"array, this one holds "
                                                    f"{[m.filename for m in members]}")
                    with z.open(members[0]) as member:
                        arr = one_array(member, members[0].file_size,
                                        f" (member {members[0].filename})")
            except zipfile.BadZipFile as exc:
                raise fio.FormatError(path, f"not a .npy or .npz file: {exc}") from None
    flow = np.array(arr, dtype=np.float32, order="C")   # a copy: NaN is written into it
    flow[~fio.flow_valid(flow)] = np.nan
    return flow


def _read_flow_file(path):
    """A flow file by flowmotion.io.read_flow (.flo, KITTI PNG; .npy/.npz
    once io reads them, by _load_numpy_flow before)."""
    from . import io as fio
    if os.fspath(path).lower().endswith((".npy", ".npz")) and \
            not hasattr(fio, "read_npy_flow"):
        return _load_numpy_flow(path)
    return fio.read_flow(path)


def _read_items(items, start, key, shape, method, errors_mode, pairs, flow_options, frame,
                rows, good, block):
    """Read (or compute: pairs) each item's field into block[len(good)];
    a failure is raised (InputError) or recorded in rows[i]."""
    for i, item in enumerate(items):
        try:
            if pairs:
                from . import flow as fmflow
                f0, f1 = frame(item[0]), frame(item[1])
                flow = fmflow.horn_schunck(f0, f1, context=_worker().context(key[0]),
                                           **flow_options)
            else:
                flow = _read_flow_file(item)
            if shape is None:
                raise errors.InvalidArgumentError(
                    "the field size is unknown (the client could read none of the files): "
                    "pass size=(width, height)", code=3)
            if flow.shape != shape + (2,):
                raise errors.InvalidArgumentError(
                    f"a field of {flow.shape[1]} x {flow.shape[0]} pixels; the input's fields "
                    f"are {shape[1]} x {shape[0]} (the first file's size, or size=)", code=3)
        except Exception as exc:
            what = " and ".join(os.fspath(p) for p in item) if pairs else os.fspath(item)
            if errors_mode == "raise":
                raise InputError(f"field {start + i} of the input: cannot use {what}: "
                                 f"{type(exc).__name__}: {exc}", start + i, what) from None
            rows[i] = _error_row(method, exc)
            continue
        block[len(good)] = flow
        good.append(i)
    return block


def _path_task(items, start, key, shape, method, errors_mode, pairs, flow_options, mask,
               robust):
    """One Dask task over files: flow files, or (frame0, frame1) image
    pairs whose Horn-Schunck flow is computed here. Each file is read on
    this worker; one that cannot be read (or has another size) is raised
    (InputError) or recorded in its row, and the others are estimated."""
    from . import io as fio
    st = _worker()
    n = len(items)
    rows = [None] * n
    good = []
    block = np.empty((n,) + shape + (2,), np.float32) if shape is not None else None
    frames = {}   # path -> grey image, or the exception reading it (pairs share frames)

    def frame(path):
        if path not in frames:
            try:
                frames[path] = fio.read_gray(path)
            except Exception as exc:
                frames[path] = exc.with_traceback(None)   # raised again for the next pair
        if isinstance(frames[path], Exception):
            raise frames[path]
        return frames[path]

    try:
        block = _read_items(items, start, key, shape, method, errors_mode, pairs,
                            flow_options, frame, rows, good, block)
    finally:
        frames.clear()
    if good:
        def where(j):
            item = items[good[j]]
            what = " and ".join(os.fspath(p) for p in item) if pairs else os.fspath(item)
            return f"field {start + good[j]} of the input ({what})"
        done = _estimate_fields(block[:len(good)], None, key, method, errors_mode, where,
                                mask=mask, robust=robust)
        for i, row in zip(good, done):
            rows[i] = row
    block = None
    columns = list(COLUMNS)
    for row, item in zip(rows, items):
        if pairs:
            row["frame0"], row["frame1"] = os.fspath(item[0]), os.fspath(item[1])
        else:
            row["path"] = os.fspath(item)
    columns += ["frame0", "frame1"] if pairs else ["path"]
    with st.lock:
        st.tasks += 1
        st.fields += n
    return _frame(rows, columns, start, n)


def _frames_module():
    """flowmotion.frames (the video reader, PyAV), or a clear error."""
    try:
        from . import frames
    except ImportError as exc:
        raise ImportError(f"video input needs flowmotion.frames and PyAV (pip install "
                          f"'flowmotion[video]'): {exc}") from None
    return frames


_VIDEO_BLOCK = 8   # flow fields held per video task at a time (memory: a few frames + these)


def _video_task(path, key, shape, method, errors_mode, flow_options, mask, robust, chunk):
    """One Dask task per video: its frames decoded here one at a time
    (flowmotion.frames.video_frames), the Horn-Schunck flow of each
    consecutive pair, estimated `min(chunk, 8)` pairs at a time. A pair
    whose flow fails is raised or recorded; a frame that cannot be decoded
    ends the video (its row says after which frame)."""
    from . import flow as fmflow
    frames = _frames_module()
    st = _worker()
    n_block = max(1, min(chunk, _VIDEO_BLOCK))
    block = np.empty((n_block,) + shape + (2,), np.float32)
    pending, rows = [], []    # pending: (frame0, frame1, time0, time1) of the fields in block

    def where(j):
        return f"frames {pending[j][0]}-{pending[j][1]} of {path}"

    def flush():
        if pending:
            done = _estimate_fields(block[:len(pending)], None, key, method, errors_mode, where,
                                    mask=mask, robust=robust)
            rows.extend(dict(r, video=path, frame0=a, frame1=b, time0=ta, time1=tb)
                        for r, (a, b, ta, tb) in zip(done, pending))
            pending.clear()

    def failed(exc, a, b, ta, tb, what):
        if errors_mode == "raise":
            raise InputError(f"{path}: {what}: {type(exc).__name__}: {exc}", None, path)
        rows.append(dict(_error_row(method, exc), video=path, frame0=a, frame1=b, time0=ta,
                         time1=tb))

    prev = None
    it = frames.video_frames(path)
    while True:
        try:
            frame = next(it, None)
        except Exception as exc:
            flush()
            last = -1 if prev is None else prev.index
            failed(exc, last, None, None if prev is None else prev.time, None,
                   f"cannot read the frame after frame {last}")
            break
        if frame is None:
            break
        if frame.image.shape != shape:
            flush()
            failed(errors.InvalidArgumentError(
                f"frames of {frame.image.shape[1]} x {frame.image.shape[0]} pixels; the input's "
                f"fields are {shape[1]} x {shape[0]} (the first video's size, or size=)",
                code=3), frame.index, None, frame.time, None, f"frame {frame.index}")
            break
        if prev is not None:
            try:
                flow = fmflow.horn_schunck(prev.image, frame.image,
                                           context=st.context(key[0]), **flow_options)
            except Exception as exc:
                flush()
                failed(exc, prev.index, frame.index, prev.time, frame.time,
                       f"frames {prev.index}-{frame.index}")
            else:
                block[len(pending)] = flow
                pending.append((prev.index, frame.index, prev.time, frame.time))
                if len(pending) == n_block:
                    flush()
        prev = frame
    flush()
    it.close()
    with st.lock:
        st.tasks += 1
        st.fields += len(rows)
    return _frame(rows, list(COLUMNS) + list(_VIDEO_COLUMNS), None, len(rows))


_VIDEO_COLUMNS = ("video", "frame0", "frame1", "time0", "time1")


def _natural_key(path):
    """Sort key: the name with its digit runs as numbers (frame_9 before
    frame_10), then the whole path."""
    name = os.path.basename(os.fspath(path))
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)], \
        os.fspath(path)


def _is_path(value):
    return isinstance(value, (str, os.PathLike))


def _expand(data, suffixes, what):
    """The sorted files of a folder (by suffix), of a glob pattern, or one
    file, as a list of str."""
    text = os.fspath(data)
    if os.path.isdir(text):
        with os.scandir(text) as entries:
            found = [e.path for e in entries
                     if e.name.lower().endswith(suffixes) and e.is_file()]
        if not found:
            raise ValueError(f"no {what} ({', '.join(suffixes)}) in the folder {text}")
        return sorted(found, key=_natural_key)
    if isinstance(data, str) and any(c in text for c in "*?["):
        found = [p for p in glob.glob(text) if os.path.isfile(p)]
        if not found:
            raise ValueError(f"the pattern {text!r} matches no file")
        return sorted(found, key=_natural_key)
    return [text]


def _path_items(data, pairs):
    """The items of a path input: flow files, or (frame0, frame1) pairs."""
    if _is_path(data):
        if pairs:
            frames = _expand(data, FRAME_SUFFIXES, "frame images")
        else:
            return _expand(data, FLOW_SUFFIXES, "flow files")
    else:
        items = list(data)
        if not pairs:
            return [os.fspath(p) for p in items]
        if all(isinstance(p, (tuple, list)) for p in items):
            if not all(len(p) == 2 and all(_is_path(q) for q in p) for p in items):
                raise ValueError("frame pairs must be (frame0, frame1) paths")
            return [(os.fspath(a), os.fspath(b)) for a, b in items]
        frames = [os.fspath(p) for p in items]
    if len(frames) < 2:
        raise ValueError(f"a sequence of frames needs at least 2 images, got {len(frames)}")
    return list(zip(frames[:-1], frames[1:]))


VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".mkv", ".webm", ".avi", ".mpg", ".mpeg")


def _video_list(data, pairs):
    """The video paths of ``data`` (one path or a list, by suffix), or None."""
    if not pairs:
        return None
    items = [data] if _is_path(data) else data if isinstance(data, (list, tuple)) else None
    if not items or not all(_is_path(p) for p in items):
        return None
    names = [os.fspath(p) for p in items]
    if all(n.lower().endswith(VIDEO_SUFFIXES) and not os.path.isdir(n) for n in names):
        return names
    return None


def _is_path_input(data, pairs):
    if _is_path(data):
        return True
    if not isinstance(data, (list, tuple)) or not data:
        return False
    if pairs and all(isinstance(p, (tuple, list)) for p in data):
        return all(all(_is_path(q) for q in p) for p in data)   # lengths: _path_items
    return all(_is_path(p) for p in data)


# -- the client side ---------------------------------------------------------
def _plan_key(camera, width, height, device, options):
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be a flowmotion.Camera, got {camera!r}")
    from ._core import _plan_options
    checked = _plan_options(options)   # names and values, before any task runs
    return (device, int(width), int(height), (camera.fx, camera.fy, camera.cx, camera.cy)
            + ((camera.dist,) if camera.dist else ()),  # Camera(*cam) on the worker
            tuple(sorted(checked.items())))


def _compute(tasks, client):
    import dask
    if client is not None:
        return client.gather(client.compute(tasks))
    return list(dask.compute(*tasks))


def _client_size(items, pairs, errors_mode):
    """(height, width) of the input's fields from its first readable file
    (a flow file read whole, or a frame's image header), or None."""
    from . import io as fio
    for i, item in enumerate(items):
        try:
            if pairs:
                w, h = fio.image_size(item[0])
                return h, w
            return _read_flow_file(item).shape[:2]
        except Exception as exc:
            if errors_mode == "raise":
                what = item[0] if pairs else item
                raise InputError(f"field {i} of the input: cannot use {what}: "
                                 f"{type(exc).__name__}: {exc}", i, what) from None
    return None


def _one_mask(mask, shape):
    """The mask= argument (an array or a mask image's path, read here) as
    an (H, W) bool array, checked against the fields' size."""
    if mask is None:
        return None
    if _is_path(mask):
        from . import io as fio
        mask = fio.read_mask(mask)
    mask = np.asarray(mask)
    if shape is not None and mask.shape != tuple(shape):
        raise ValueError(f"mask must have the fields' shape {tuple(shape)}, got {mask.shape}")
    if mask.dtype.kind not in "biu":
        raise TypeError(f"mask must be boolean or integer (non-zero = use the pixel), got "
                        f"{mask.dtype}")
    return mask != 0


def _estimate_paths(data, key_of, method, errors_mode, pairs, flow_options, mask, robust,
                    size, chunk, client):
    import dask
    import pandas as pd
    items = _path_items(data, pairs)
    if size is not None:
        shape = _checked_size(size)
    else:
        shape = _client_size(items, pairs, errors_mode)
    key = key_of(shape[1], shape[0]) if shape is not None else None
    mask = _one_mask(mask, shape)
    mask = None if mask is None else dask.delayed(mask, pure=True)   # shipped once
    task = dask.delayed(_path_task, pure=False)   # the files may change between calls
    tasks = [task(items[s:s + chunk], s, key, shape, method, errors_mode, pairs, flow_options,
                  mask, robust) for s in range(0, len(items), chunk)]
    dfs = _compute(tasks, client)
    columns = list(COLUMNS) + (["frame0", "frame1"] if pairs else ["path"])
    if not dfs:
        return pd.DataFrame(columns=columns).rename_axis("field")
    return pd.concat(dfs)


def _estimate_videos(videos, key_of, method, errors_mode, flow_options, mask, robust, size,
                     chunk, client):
    import dask
    import pandas as pd
    if size is not None:
        shape = _checked_size(size)
    else:
        shape = None
        for i, v in enumerate(videos):
            try:
                info = _frames_module().video_info(v)
                shape = (info.height, info.width)
                break
            except ImportError:
                raise
            except Exception as exc:
                if errors_mode == "raise":
                    raise InputError(f"{v}: cannot read the video's header: "
                                     f"{type(exc).__name__}: {exc}", None, v) from None
        if shape is None:
            raise InputError("no video's header could be read: pass size=(width, height)")
    key = key_of(shape[1], shape[0])
    mask = _one_mask(mask, shape)
    mask = None if mask is None else dask.delayed(mask, pure=True)
    task = dask.delayed(_video_task, pure=False)
    dfs = _compute([task(v, key, shape, method, errors_mode, flow_options, mask, robust, chunk)
                    for v in videos], client)
    df = pd.concat(dfs) if dfs else pd.DataFrame(columns=list(COLUMNS) + list(_VIDEO_COLUMNS))
    df.index = pd.RangeIndex(0, len(df), name="field")
    return df


def _checked_size(size):
    """(height, width) of a size=(width, height) argument."""
    if not (isinstance(size, (tuple, list)) and len(size) == 2 and
            all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise ValueError(f"size must be (width, height) in pixels, got {size!r}")
    return (size[1], size[0])


def estimate(data, camera: Camera, method: str = DEFAULT_METHOD, *, pairs: bool = False,
             masks=None, mask=None, robust: str | None = None, layout: str = "nhw2",
             order: str = "uv", size=None, chunk: int = 64, errors: str = "raise",
             flow_options: dict | None = None, device: str | int | None = None, client=None,
             **plan_options):
    """Estimate the motion of every field of ``data`` on Dask; returns a
    pandas DataFrame indexed by input position (``field``) with the columns
    of ``COLUMNS`` (and ``path``, or ``frame0`` / ``frame1``, for files).
    See the module docstring for the inputs. ``mask``: one (H, W) mask (or
    a mask image's path) for every field; ``masks``: one per field (arrays
    only). ``robust``, ``layout``, ``order``: as in ``Plan.estimate_many``
    (layouts for arrays and bags of fields; files are read in their own
    format). ``size=(width, height)``: the fields' size for file inputs
    (default: the first file's, read by the client). ``client``: a
    ``distributed.Client`` (default: Dask's current scheduler, i.e. the
    active Client if there is one). ``device`` and ``plan_options``
    (spacing, mask_size, ...) are those of ``Context`` and ``Context.plan``."""
    (dask, da, db, pd) = _require("dask", "dask.array", "dask.bag", "pandas")
    from ._core import _layout, _robust_id
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    if errors not in ("raise", "record"):
        raise ValueError(f"errors must be 'raise' or 'record', got {errors!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    _robust_id(robust)
    planar, _ = _layout(layout, order, many=True)
    bad = _auto_robust_message(method, robust)
    if bad:
        raise ValueError(bad)
    flow_options = dict(flow_options or {})
    if flow_options and not pairs:
        raise ValueError("flow_options apply to pairs=True only")
    if pairs and (layout, order) != ("nhw2", "uv"):
        raise ValueError("layout and order apply to flow fields, not to frame pairs")
    if device is not None and not isinstance(device, (str, int)):
        raise TypeError(f"device must be None, an index or a name, got {device!r}")
    if mask is not None and masks is not None:
        raise ValueError("give mask= (one mask for every field) or masks= (one per field), "
                         "not both")
    if isinstance(data, (list, tuple)) and not data:
        return pd.DataFrame(columns=list(COLUMNS)).rename_axis("field")
    videos = _video_list(data, pairs)
    if videos is not None:
        if masks is not None:
            raise ValueError("masks= (one per field) is for array inputs; videos take mask=")
        if (layout, order) != ("nhw2", "uv"):
            raise ValueError("layout and order apply to flow fields, not to frame pairs")
        _plan_key(camera, 3, 3, device, plan_options)
        return _estimate_videos(videos, lambda w, h: _plan_key(camera, w, h, device,
                                                                plan_options),
                                method, errors, flow_options, mask, robust, size, chunk, client)
    if _is_path_input(data, pairs):
        if masks is not None:
            raise ValueError("masks= (one per field) is for array inputs; files take mask=")
        if (layout, order) != ("nhw2", "uv"):
            raise ValueError("layout and order apply to arrays; files are read in their own "
                             "format's layout")
        _plan_key(camera, 3, 3, device, plan_options)   # camera and options, checked now

        def key_of(w, h):
            return _plan_key(camera, w, h, device, plan_options)
        return _estimate_paths(data, key_of, method, errors, pairs, flow_options, mask,
                               robust, size, chunk, client)
    if size is not None:
        raise ValueError("size= is for file inputs (arrays and bags have their shape)")
    task = dask.delayed(_task, pure=True)
    extra = dict(robust=robust, layout=layout, order=order)

    if isinstance(data, db.Bag):
        if masks is not None:
            raise ValueError("masks are supported for array inputs only")
        first = data.take(1, npartitions=-1, compute=True)
        if not first:
            return pd.DataFrame(columns=list(COLUMNS)).rename_axis("field")
        f0 = first[0]
        if pairs:
            if len(f0) != 2:
                raise ValueError("with pairs=True the bag's items must be (frame0, frame1)")
            h, w = np.shape(f0[0])[:2]
        else:
            shape = np.shape(f0)
            if len(shape) != 3 or shape[0 if planar else 2] != 2:
                words = "(2, H, W)" if planar else "(H, W, 2)"
                raise ValueError(f"the bag's items must be {words} flow fields for layout "
                                 f"{layout!r}, got shape {shape}")
            h, w = shape[1:] if planar else shape[:2]
        key = _plan_key(camera, w, h, device, plan_options)
        one = _one_mask(mask, (h, w))
        one = None if one is None else dask.delayed(one, pure=True)
        parts = data.to_delayed()
        dfs = _compute([task(p, None, key, method, errors, pairs, flow_options, None, i,
                             mask=one, **extra)
                        for i, p in enumerate(parts)], client)
        start = 0
        for df in dfs:
            df.index = pd.RangeIndex(start, start + len(df), name="field")
            start += len(df)
        return pd.concat(dfs) if dfs else pd.DataFrame(columns=list(COLUMNS))

    if isinstance(data, np.ndarray):
        data = da.from_array(data, chunks=(chunk,) + data.shape[1:])
    if not isinstance(data, da.Array):
        raise TypeError("data must be a dask array, a numpy array, a dask bag, or file paths "
                        f"(a folder, a glob pattern or a list), got {type(data).__name__}")
    if pairs:
        if data.ndim != 4 or data.shape[1] != 2:
            raise ValueError(f"with pairs=True data must be (N, 2, H, W) frame pairs, got shape "
                             f"{data.shape}")
        h, w = data.shape[2:]
    elif planar:
        if data.ndim != 4 or data.shape[1] != 2:
            raise ValueError(f"data must be (N, 2, H, W) flow fields for layout {layout!r}, "
                             f"got shape {data.shape}")
        h, w = data.shape[2:]
    else:
        if data.ndim != 4 or data.shape[3] != 2:
            raise ValueError(f"data must be (N, H, W, 2) flow fields, got shape {data.shape}"
                             + ("; (N, 2, H, W) arrays take layout='n2hw'"
                                if data.ndim == 4 and data.shape[1] == 2 else ""))
        h, w = data.shape[1:3]
    if data.dtype.kind not in ("f" if not pairs else "uif"):
        raise TypeError(f"data must be floating-point flow, got dtype {data.dtype}")
    key = _plan_key(camera, w, h, device, plan_options)
    one = _one_mask(mask, (h, w))
    one = None if one is None else dask.delayed(one, pure=True)
    data = data.rechunk({1: -1, 2: -1, 3: -1})
    mblocks = None
    if masks is not None:
        if pairs:
            raise ValueError("masks are not supported with pairs=True")
        if isinstance(masks, np.ndarray):
            masks = da.from_array(masks)
        if not isinstance(masks, da.Array) or masks.shape != (data.shape[0], h, w):
            raise ValueError(f"masks must be an array of shape {(data.shape[0], h, w)}, got "
                             f"{getattr(masks, 'shape', type(masks).__name__)}")
        masks = masks.rechunk((data.chunks[0], -1, -1))
        mblocks = masks.to_delayed().ravel()
    blocks = data.to_delayed().ravel()
    starts = np.concatenate([[0], np.cumsum(data.chunks[0])[:-1]]).astype(int)
    tasks = [task(b, None if mblocks is None else mblocks[i], key, method, errors, pairs,
                  flow_options, int(starts[i]), i, mask=one, **extra)
             for i, b in enumerate(blocks)]
    dfs = _compute(tasks, client)
    if not dfs:
        return pd.DataFrame(columns=list(COLUMNS)).rename_axis("field")
    return pd.concat(dfs)
