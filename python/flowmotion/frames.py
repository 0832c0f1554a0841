"""Frames from video files and image sequences, as grey float32 images.

Video (MP4/MOV, MKV/WebM, AVI, and whatever else FFmpeg reads) is decoded
by FFmpeg through PyAV (the optional extra ``video``: ``pip install
'flowmotion[video]'``).  :func:`video_frames` is a generator: one decoded
frame at a time is converted to grey and handed on, so the memory used is
that of a few frames (PyAV's decoder may hold some for reordering)
whatever the length of the video.

Grey: for 8-bit YUV and grey pixel formats (yuv420p, yuvj420p, yuv422p,
yuv444p, nv12, gray, ..., what nearly every camera and encoder produces)
the luma plane Y as stored, 0..255 (limited-range video keeps its 16..235:
the range is not expanded); any other pixel format (RGB, palette, more
than 8 bits) is converted to 8-bit RGB by FFmpeg's swscale and then to grey
by the ITU-R BT.601 weights 0.299 R + 0.587 G + 0.114 B, as
:func:`flowmotion.io.read_gray` does for images.

Timestamps: seconds, ``pts * time_base`` of each decoded frame as the file
gives them (the first frame need not be at 0); where the container gives
no pts (some AVI files), the frame's index divided by the stream's average
rate, and None when that is unknown too.

Bounds, as for images (:mod:`flowmotion.io`): only regular files are
opened, the frame size is checked against ``flowmotion.io.max_pixels()``
before the first frame is decoded, and a frame whose size differs from the
first one is an error (the stream changed resolution).  What FFmpeg
reports about a bad file becomes a :class:`flowmotion.io.FormatError`
naming the file.
"""
from __future__ import annotations

import dataclasses
import os
import re
from typing import Iterator, NamedTuple

import numpy as np

from .io import (FormatError, MissingDependencyError, _check_pixels, _fspath, _open_regular,
                 image_size, read_gray)

__all__ = ["VideoInfo", "Frame", "is_video", "video_info", "video_frames", "image_files",
           "natural_key", "image_frames", "check_images", "IMAGE_SUFFIXES", "VIDEO_SUFFIXES"]

IMAGE_SUFFIXES = (".png", ".pgm", ".ppm", ".pnm", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp",
                  ".webp", ".gif", ".jp2")
VIDEO_SUFFIXES = (".mp4", ".m4v", ".mov", ".mkv", ".webm", ".avi", ".mpg", ".mpeg", ".ts",
                  ".mts", ".flv", ".ogv", ".3gp")
_Y_FORMATS = re.compile(r"^(gray|yuvj?4[0-4][0-4]p|yuva4[0-4][0-4]p|nv12|nv21|nv16|nv24)$")


class Frame(NamedTuple):
    """One decoded frame: its index in the stream (0, 1, ...), its time in
    seconds (or None), and the grey image, float32 (H, W) in 0..255."""
    index: int
    time: "float | None"
    image: np.ndarray


@dataclasses.dataclass(frozen=True)
class VideoInfo:
    """What a video's header says: frame size, the number of frames (None
    where the container does not say, e.g. MKV), the average frame rate
    and duration (None when unknown), the codec and pixel format."""
    path: str
    width: int
    height: int
    frames: "int | None"
    fps: "float | None"
    duration: "float | None"
    codec: str
    pixel_format: "str | None"


def natural_key(name):
    """Sort key: digit runs compare as numbers (frame2 < frame10), the rest
    case-insensitively, ties by the exact name."""
    text = os.fspath(name)
    parts = re.split(r"(\d+)", text)
    return [(0, int(p), "") if p.isdigit() else (1, 0, p.lower()) for p in parts], text


def image_files(folder) -> list:
    """The images in ``folder`` (not its sub-folders; hidden files
    skipped), by suffix (IMAGE_SUFFIXES, any case), in natural order."""
    names = [n for n in os.listdir(folder) if not n.startswith(".")
             and n.lower().endswith(IMAGE_SUFFIXES)
             and os.path.isfile(os.path.join(folder, n))]
    return [os.path.join(folder, n) for n in sorted(names, key=natural_key)]


def _sniff_video(head):
    """True when the first bytes are those of a video container."""
    return (head[4:8] in (b"ftyp", b"moov", b"mdat", b"wide", b"free")  # MP4, MOV, 3GP
            or head[:4] == b"\x1a\x45\xdf\xa3"                           # Matroska, WebM
            or (head[:4] == b"RIFF" and head[8:12] in (b"AVI ", b"AVIX"))
            or head[:3] == b"FLV"
            or head[:4] == b"\x00\x00\x01\xba"                           # MPEG program stream
            or (len(head) > 188 and head[0] == 0x47 and head[188] == 0x47))  # MPEG-TS


def is_video(path) -> bool:
    """Whether ``path`` is a video file, by its first bytes (MP4/MOV/3GP,
    MKV/WebM, AVI, FLV, MPEG-PS/TS) or, failing that, its suffix."""
    f, _ = _open_regular(path)
    with f:
        head = f.read(192)
    return _sniff_video(head) or _fspath(path).lower().endswith(VIDEO_SUFFIXES)


def _av():
    try:
        import av
    except ImportError as exc:
        raise MissingDependencyError(
            "reading video needs PyAV (FFmpeg), the optional extra 'video': "
            "pip install 'flowmotion[video]'", name="av") from exc
    return av


def _av_errors(av):
    """What PyAV raises for what FFmpeg reports (InvalidDataError, EOFError, ...)."""
    return (av.error.FFmpegError,)


def _open_container(path):
    """(file, container, video stream) of a regular file, or FormatError."""
    av = _av()
    f, _ = _open_regular(path)
    try:
        try:
            container = av.open(f, mode="r")
        except _av_errors(av) as exc:
            raise FormatError(path, f"not a video FFmpeg can read: {_av_text(exc)}") from None
        if not container.streams.video:
            container.close()
            raise FormatError(path, "holds no video stream")
    except BaseException:
        f.close()
        raise
    return f, container, container.streams.video[0]


def _av_text(exc):
    text = getattr(exc, "strerror", None) or str(exc)
    return " ".join(str(text).split()) or type(exc).__name__


def _stream_info(path, container, stream):
    cc = stream.codec_context
    width, height = int(cc.width or 0), int(cc.height or 0)
    if width < 1 or height < 1:
        raise FormatError(path, f"the video stream has no frame size ({width}x{height})")
    _check_pixels(path, width, height, "video")
    frames = int(stream.frames or 0) or None
    fps = float(stream.average_rate) if stream.average_rate else None
    duration = None
    if stream.duration is not None and stream.time_base is not None:
        duration = float(stream.duration * stream.time_base)
    elif container.duration is not None:
        duration = container.duration / 1e6  # AV_TIME_BASE
    pix = cc.pix_fmt if isinstance(cc.pix_fmt, str) else getattr(cc.format, "name", None)
    return VideoInfo(_fspath(path), width, height, frames, fps, duration, cc.name, pix)


def video_info(path) -> VideoInfo:
    """The header of a video file (first video stream), checked: a video
    stream exists, its frame size is within the pixel limit."""
    f, container, stream = _open_container(path)
    with f, container:
        return _stream_info(path, container, stream)


def _plane(plane, dtype=np.uint8):
    """An (height, width) view of a frame plane without its row padding."""
    itemsize = np.dtype(dtype).itemsize
    rows = np.frombuffer(plane, dtype=dtype)
    return rows.reshape(plane.height, plane.line_size // itemsize)[:, :plane.width]


def _gray(frame):
    """float32 (H, W) grey of a decoded frame (see the module's notes)."""
    name = frame.format.name
    if _Y_FORMATS.match(name):
        y = _plane(frame.planes[0])
        if y.shape != (frame.height, frame.width):
            raise FormatError(None, f"luma plane {y.shape} for a {frame.width}x{frame.height} "
                                    f"frame")
        return y.astype(np.float32)
    rgb = frame.to_ndarray(format="rgb24").astype(np.float32)
    return 0.299 * rgb[:, :, 0] + 0.587 * rgb[:, :, 1] + 0.114 * rgb[:, :, 2]


def video_frames(path, max_frames: "int | None" = None) -> Iterator[Frame]:
    """Decode the first video stream of ``path`` frame by frame: yields
    :class:`Frame` (index, time in seconds, grey float32 (H, W)), at most
    ``max_frames``.  Only the frame being handed on is kept (the grey image
    is a copy, not a view of FFmpeg's buffer).  Errors: FormatError naming
    the file (not a video, no video stream, a frame that cannot be decoded,
    a change of frame size), SizeLimitError for frames above the pixel
    limit, MissingDependencyError without PyAV."""
    av = _av()
    errors = _av_errors(av)
    f, container, stream = _open_container(path)
    with f, container:
        info = _stream_info(path, container, stream)
        rate = info.fps
        index = 0
        try:
            for frame in container.decode(stream):
                if max_frames is not None and index >= max_frames:
                    break
                if (frame.width, frame.height) != (info.width, info.height):
                    raise FormatError(path, f"frame {index} is {frame.width}x{frame.height}, "
                                            f"the stream started at {info.width}x{info.height} "
                                            f"(a change of frame size is not supported)")
                if frame.pts is not None and frame.time_base is not None:
                    t = float(frame.pts * frame.time_base)
                elif rate:
                    t = index / rate
                else:
                    t = None
                try:
                    image = _gray(frame)
                except FormatError as exc:
                    raise FormatError(path, f"frame {index}: {exc.problem}") from None
                del frame
                yield Frame(index, t, image)
                index += 1
        except errors as exc:
            raise FormatError(path, f"cannot decode frame {index}: {_av_text(exc)}") from None


def image_frames(paths) -> Iterator[Frame]:
    """Frames from image files in the given order: :class:`Frame` with the
    index, time None and :func:`flowmotion.io.read_gray`'s image."""
    for i, p in enumerate(paths):
        yield Frame(i, None, read_gray(p))


def check_images(paths):
    """(width, height) of a list of images from their headers, all of one
    size (else FormatError naming the first that differs)."""
    size = None
    for p in paths:
        w, h = image_size(p)
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            raise FormatError(p, f"is {w}x{h}, the first image {_fspath(paths[0])!r} is "
                                 f"{size[0]}x{size[1]}; expected images of one size")
    return size
