"""Bad arguments to the Python API (issue 10, section 8): each one raises
one plain exception naming the argument and what was expected, before any
C call (the C library is replaced by a tripwire while the call runs)."""
import numpy as np
import pytest

import flowmotion
import flowmotion.flow as fmflow
from flowmotion import _core, errors


class Tripwire:
    """Stands in for the cffi ``lib``: constants pass, any function call
    fails the test."""

    def __init__(self, real):
        self._real = real

    def __getattr__(self, name):
        value = getattr(self._real, name)
        if callable(value):
            def called(*args):
                raise AssertionError(f"{name} was called before the input was checked")
            return called
        return value


@pytest.fixture
def no_c(monkeypatch):
    """Calls made inside ``with no_c():`` must not reach the C library."""
    import contextlib

    @contextlib.contextmanager
    def guard():
        with monkeypatch.context() as m:
            m.setattr(_core, "lib", Tripwire(_core.lib))
            m.setattr(fmflow, "lib", Tripwire(fmflow.lib))
            yield
    return guard


CAM = flowmotion.Camera(50.0, 55.0, 19.5, 14.5)
FLOW = np.zeros((30, 40, 2), np.float32)


@pytest.mark.parametrize("args,exc,words", [
    (("55", 55.0, 1.0, 1.0), TypeError, "Camera.fx must be a real number, got '55'"),
    ((55.0, True, 1.0, 1.0), TypeError, "Camera.fy must be a real number, got True"),
    ((55.0, 55.0, None, 1.0), TypeError, "Camera.cx must be a real number, got None"),
    ((55.0, 55.0, 1.0, [1.0]), TypeError, "Camera.cy must be a real number, got [1.0]"),
    ((55.0, 55.0, 1.0, np.array([1.0, 2.0])), TypeError, "Camera.cy must be a real number"),
    ((55.0, 55.0, 1.0, 1 + 2j), TypeError, "Camera.cy must be a real number"),
    ((55.0, 55.0, 1.0, 10 ** 400), errors.InvalidArgumentError, "Camera.cy must be finite"),
])
def test_camera_refuses_non_numbers(args, exc, words):
    """Camera('55', True, ...) was accepted (float('55'), float(True))."""
    with pytest.raises(exc) as info:
        flowmotion.Camera(*args)
    assert words in str(info.value)


def test_camera_accepts_numpy_and_integer_numbers():
    cam = flowmotion.Camera(np.float32(50), np.int64(55), 19, np.float64(14.5))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (50.0, 55.0, 19.0, 14.5)
    assert all(type(v) is float for v in (cam.fx, cam.fy, cam.cx, cam.cy))
    assert flowmotion.Camera(*np.array([50.0, 55.0, 19.5, 14.5])) == CAM


@pytest.mark.parametrize("call,exc,words", [
    # spacing=[8] gave "unhashable type: 'list'" from the plan cache
    (lambda: flowmotion.estimate(FLOW, CAM, spacing=[8]), TypeError,
     "option spacing must be an integer, got [8]"),
    (lambda: flowmotion.estimate(FLOW, CAM, sigma_n={}), TypeError,
     "option sigma_n must be a number, got {}"),
    (lambda: flowmotion.estimate(FLOW, CAM, separable=[1]), TypeError,
     "option separable must be True or False, got [1]"),
    (lambda: flowmotion.estimate(FLOW, CAM, colour="red"), TypeError,
     "unknown plan option(s) ['colour']"),
    (lambda: flowmotion.estimate(FLOW, CAM, robust=["tukey"]), TypeError,
     "robust must be None or one of"),
    (lambda: flowmotion.estimate(FLOW, CAM, seed=-1), errors.InvalidArgumentError,
     "option seed must be in [0, 2^64)"),
    (lambda: flowmotion.estimate(FLOW, CAM, max_iterations=2 ** 31),
     errors.InvalidArgumentError, "option max_iterations must be in"),
    (lambda: flowmotion.estimate(FLOW, "camera"), TypeError,
     "camera must be a flowmotion.Camera, got 'camera'"),
    # a method name with an embedded NUL was accepted (C saw "bh-translation")
    (lambda: flowmotion.estimate(FLOW, CAM, method="bh-translation\0junk"),
     errors.UnknownMethodError, "unknown method 'bh-translation\\x00junk'"),
    (lambda: flowmotion.estimate(FLOW, CAM, method=b"bh-translation"), TypeError,
     "method must be a string"),
    (lambda: flowmotion.estimate(FLOW, CAM, method="ransac"), errors.UnknownMethodError,
     "one of bh-translation, "),
])
def test_estimate_arguments(no_c, call, exc, words):
    with no_c():
        with pytest.raises(exc) as info:
            call()
    assert words in str(info.value), str(info.value)


@pytest.mark.parametrize("w,h,exc,words,flowplan_words", [
    # width 2**31 was a raw cffi OverflowError
    (2 ** 31, 10, errors.InvalidArgumentError, "width must be at most 2147483647, got 2147483648",
     "width must be at most 2147483647"),
    (10, 2 ** 40, errors.InvalidArgumentError, "height must be at most 2147483647",
     "height must be at most"),
    (-2 ** 70, 10, errors.InvalidArgumentError, "width must be at least 3",
     "frames must be at least 8 x 8 pixels, got width=-1180591620717411303424 height=10"),
    (2, 10, errors.InvalidArgumentError, "width must be at least 3, got 2",
     "frames must be at least 8 x 8 pixels"),
    (2 ** 20, 2 ** 12, errors.InvalidArgumentError,
     "a field of 1048576 x 4096 pixels exceeds the 2^31-pixel limit", "exceeds the 2^31-pixel"),
    ("640", 480, TypeError, "width must be an integer, got '640'", "width must be an integer"),
    (640.0, 480, TypeError, "width must be an integer, got 640.0", "width must be an integer"),
    (640, True, TypeError, "height must be an integer, got True", "height must be an integer"),
])
def test_plan_sizes(ctx, no_c, w, h, exc, words, flowplan_words):
    with no_c():
        with pytest.raises(exc) as info:
            ctx.plan(w, h, CAM)
        assert words in str(info.value), str(info.value)
        with pytest.raises(exc) as info:
            fmflow.FlowPlan(ctx, w, h)
        assert flowplan_words in str(info.value), str(info.value)


@pytest.mark.parametrize("kw,exc,words", [
    ({"alpha": [0.1]}, TypeError, "alpha must be a number, got [0.1]"),
    ({"levels": "4"}, TypeError, "levels must be an integer, got '4'"),
    ({"median": 4.0}, TypeError, "median must be an integer, got 4.0"),
    ({"warps": 2 ** 40}, errors.InvalidArgumentError, "warps must be in 1..1000"),
    ({"context": "ctx"}, TypeError, "context must be a flowmotion.Context or None"),
])
def test_horn_schunck_arguments(no_c, kw, exc, words):
    """horn_schunck(alpha=[0.1]) gave "unhashable type" from its cache."""
    f = np.zeros((24, 32), np.float32)
    with no_c():
        with pytest.raises(exc) as info:
            fmflow.horn_schunck(f, f, **kw)
    assert words in str(info.value), str(info.value)


def test_plan_call_arguments(ctx, no_c):
    with ctx.plan(40, 30, CAM) as plan:
        m = plan.estimate(np.random.default_rng(0).normal(0, 1, (30, 40, 2)))
        bad_motion = flowmotion.Motion(**{**m.__dict__, "flags": 2 ** 40})
        cases = [
            (lambda: plan.estimate(FLOW, method="bh-general\0"), errors.UnknownMethodError,
             "unknown method"),
            (lambda: plan.estimate(FLOW, robust={"tukey": 1}), TypeError, "robust must be"),
            (lambda: plan.estimate(FLOW, robust="Tukey"), ValueError,
             "robust must be None or one of ['cauchy', 'huber', 'tukey'], got 'Tukey'"),
            (lambda: plan.estimate_many(iter([FLOW]), chunk=2.0), ValueError, "chunk must be"),
            (lambda: plan.depth(FLOW, "m"), TypeError, "motion must be a flowmotion.Motion"),
            (lambda: plan.depth(FLOW, bad_motion), errors.InvalidArgumentError,
             "motion.flags must be"),
            (lambda: plan.rotation_given(FLOW, ["a", "b", "c"]), TypeError,
             "T must be 3 real numbers"),
            (lambda: plan.rotation_given(FLOW, [1, 2]), ValueError, "T must have shape (3,)"),
        ]
        with no_c():
            for call, exc, words in cases:
                with pytest.raises(exc) as info:
                    call()
                assert words in str(info.value), str(info.value)


def test_context_device_argument(no_c):
    with no_c():
        with pytest.raises(TypeError, match="device must be None, an index or a name"):
            flowmotion.Context(device=1.5)
        with pytest.raises(TypeError, match="device must be None, an index or a name"):
            flowmotion.Context(device=True)
        with pytest.raises(errors.InvalidArgumentError, match="NUL"):
            flowmotion.Context(device="cpu\0gpu")
