"""flowmotion: camera motion (translation direction, rotation, relative
depth) from dense optical flow, after Bruss & Horn (1983) and Earnshaw &
Blostein (1996), with the flow reduced by OpenCL kernels.

Conventions: flow is float32 (H, W, 2), u right and v down in pixels per
frame (other layouts by name: layout="2hw", order="vu"); camera intrinsics
in pixels; x right, y down, z forward; Omega in rad/frame; T a unit vector
with positive depth. See flowmotion.h."""
from ._core import (LAYOUTS, METHODS, Camera, Context, Motion, Plan, default_context, estimate,
                    estimate_many, list_devices)
from .errors import (BuildError, DegenerateError, FlowmotionError, ForkError,
                     InvalidArgumentError, LapackError, NoDeviceError, NoValidPixelsError,
                     OpenCLError, TooFewConstraintsError, UnknownMethodError)
from . import flow  # flowmotion.flow.horn_schunck, FlowPlan

from ._flowmotion_cffi import ffi as _ffi, lib as _lib

# the compiled library's fm_version(): the version is written once, in flowmotion.h
__version__ = _ffi.string(_lib.fm_version()).decode("ascii")
del _ffi, _lib
__all__ = [
    "LAYOUTS", "METHODS", "Camera", "Context", "Motion", "Plan", "default_context", "estimate",
    "estimate_many", "list_devices", "BuildError", "DegenerateError", "FlowmotionError",
    "ForkError", "InvalidArgumentError", "LapackError", "NoDeviceError", "NoValidPixelsError",
    "OpenCLError", "TooFewConstraintsError", "UnknownMethodError",
]
