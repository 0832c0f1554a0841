"""Exceptions raised by flowmotion: one class per C status (``fm_status``),
each carrying the status value as ``.code``."""


class FlowmotionError(Exception):
    """Base class. ``code`` is the C library's ``fm_status`` value and
    ``cl_code`` the OpenCL error behind it (0 if none)."""

    code = -1

    def __init__(self, message, code=None, cl_code=0):
        super().__init__(message)
        if code is not None:
            self.code = code
        self.cl_code = cl_code


class InvalidArgumentError(FlowmotionError, ValueError):
    """A size, camera or option out of range, or an array of the wrong shape."""


class NoValidPixelsError(FlowmotionError, ValueError):
    """Every pixel was masked out or invalid (NaN, Inf, |value| > 1e9)."""


class DegenerateError(FlowmotionError):
    """The flow field does not determine the motion (e.g. zero everywhere)."""


class TooFewConstraintsError(DegenerateError):
    """Fewer valid constraints than the method needs."""


class UnknownMethodError(FlowmotionError, ValueError):
    """The method name is not one of ``flowmotion.METHODS``."""


class OpenCLError(FlowmotionError, RuntimeError):
    """An OpenCL call failed; ``cl_code`` holds its error code."""


class NoDeviceError(OpenCLError):
    """No OpenCL platform or no matching device (install pocl-opencl-icd)."""


class BuildError(OpenCLError):
    """Kernel compilation failed; the message contains the build log."""


class LapackError(FlowmotionError, RuntimeError):
    """A LAPACKE routine reported failure."""


class ForkError(FlowmotionError, RuntimeError):
    """This process was forked (multiprocessing's "fork" start method) after
    its parent had initialised OpenCL: PoCL cannot run in such a child (it
    hangs), so every flowmotion call there raises this at once. Start the
    workers with the "spawn" or "forkserver" start method instead."""

    code = 15


# fm_status value -> exception class (MemoryError is raised for 9)
_BY_CODE = {
    1: InvalidArgumentError,  # NULL argument: a wrapper bug if it ever appears
    2: InvalidArgumentError,
    3: InvalidArgumentError,
    4: NoValidPixelsError,
    5: DegenerateError,
    6: NoDeviceError,
    7: NoDeviceError,
    8: BuildError,
    10: OpenCLError,
    11: LapackError,
    12: UnknownMethodError,
    13: NoDeviceError,
    14: TooFewConstraintsError,
    15: ForkError,  # FM_ERR_FORKED: the C library's own fork detection
}
