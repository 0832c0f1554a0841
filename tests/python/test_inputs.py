"""Every bad input raises an exception that says what was expected; good
inputs in other layouts are converted."""
import gc
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import flowmotion
import reference as ref


@pytest.fixture
def plan(ctx):
    with ctx.plan(40, 30, flowmotion.Camera(50, 55, 19.5, 14.5)) as p:
        yield p


def translation_flow(plan, rng):
    T = ref.unit((0.2, 0.1, 1))
    return ref.motion_field(plan.width, plan.height, plan.camera, T, (0, 0, 0),
                            ref.random_depth(rng, plan.width, plan.height)), T


def test_float64_and_non_contiguous_are_converted(plan, rng):
    flow, T = translation_flow(plan, rng)
    m32 = plan.estimate(flow.astype(np.float32))
    m64 = plan.estimate(flow)  # float64
    big = np.zeros((plan.height, plan.width, 4), np.float32)
    big[..., ::2] = flow
    strided = big[..., ::2]  # non-contiguous view
    assert not strided.flags.c_contiguous
    ms = plan.estimate(strided)
    fortran = np.asfortranarray(flow.astype(np.float32))
    mf = plan.estimate(fortran)
    for m in (m64, ms, mf):
        np.testing.assert_array_equal(m.T, m32.T)


@pytest.mark.parametrize("bad,exc,words", [
    (np.zeros((30, 40), np.float32), ValueError, "(height, width, 2)"),
    (np.zeros((30, 40, 3), np.float32), ValueError, "(height, width, 2)"),
    (np.zeros((31, 40, 2), np.float32), ValueError, "(30, 40, 2)"),
    (np.zeros((30, 40, 2), np.int32), TypeError, "floating-point"),
    (np.zeros((30, 40, 2), np.complex64), TypeError, "floating-point"),
    (np.zeros((30, 40, 2), object), TypeError, "floating-point"),
])
def test_bad_flow(plan, bad, exc, words):
    with pytest.raises(exc, match=None) as info:
        plan.estimate(bad)
    assert words in str(info.value)


def test_bad_mask(plan, rng):
    flow, _ = translation_flow(plan, rng)
    with pytest.raises(ValueError, match=r"mask must have shape \(30, 40\)"):
        plan.estimate(flow, mask=np.ones((40, 30), bool))
    with pytest.raises(TypeError, match="mask must be boolean"):
        plan.estimate(flow, mask=np.ones((30, 40), np.float32))
    m = plan.estimate(flow, mask=np.ones((30, 40), np.int64) * 3)  # any non-zero integer
    assert m.n_valid == 1200


def test_all_invalid_and_zero_flow(plan):
    flow = np.full((30, 40, 2), np.nan, np.float32)
    with pytest.raises(flowmotion.NoValidPixelsError, match="no valid pixel") as info:
        plan.estimate(flow)
    assert info.value.code == 4
    with pytest.raises(flowmotion.NoValidPixelsError):
        plan.estimate(np.zeros((30, 40, 2)), mask=np.zeros((30, 40), bool))
    with pytest.raises(flowmotion.DegenerateError, match="zero") as info:
        plan.estimate(np.zeros((30, 40, 2), np.float32), method="bh-translation")
    assert info.value.code == 5
    # auto (the default): no motion is an answer, not an error
    m = plan.estimate(np.zeros((30, 40, 2), np.float32))
    assert m.model == "none" and not m.has_translation and m.T_sigma_deg == 0
    assert np.all(m.T == 0) and np.all(m.omega == 0)
    flow[:] = 1e10  # the .flo unknown marker
    with pytest.raises(flowmotion.NoValidPixelsError):
        plan.estimate(flow, method="bh-rotation")


def test_unknown_method(plan):
    with pytest.raises(flowmotion.UnknownMethodError, match="bh-translation"):
        plan.estimate(np.zeros((30, 40, 2)), method="ransac-magic")
    with pytest.raises(TypeError, match="method must be a string"):
        plan.estimate(np.zeros((30, 40, 2)), method=3)


@pytest.mark.parametrize("args", [(0, 55, 1, 1), (-1, 55, 1, 1), (50, float("nan"), 1, 1),
                                  (50, 50, float("inf"), 1)])
def test_bad_camera(args):
    with pytest.raises(ValueError):
        flowmotion.Camera(*args)


def test_bad_plan_sizes(ctx):
    cam = flowmotion.Camera(50, 50, 10, 10)
    with pytest.raises(ValueError, match="width must be at least 3"):
        ctx.plan(2, 10, cam)
    with pytest.raises(TypeError, match="height must be an integer"):
        ctx.plan(10, 10.5, cam)
    with pytest.raises(TypeError, match="camera must be"):
        ctx.plan(10, 10, (50, 50, 10, 10))
    with pytest.raises(TypeError, match="unknown plan option"):
        ctx.plan(10, 10, cam, colour="blue")


def test_out_of_memory(ctx):
    # 2^31 - 2^15 pixels need a 16 GiB flow buffer, beyond the device's largest
    # allocation (2^31 pixels are beyond the 2^31 - 1 pixel limit: ValueError)
    with pytest.raises(MemoryError, match="exceed"):
        ctx.plan((1 << 16) - 1, 1 << 15, flowmotion.Camera(100, 100, 0, 0))
    with pytest.raises(ValueError, match="2\\^31 - 1"):
        ctx.plan(1 << 16, 1 << 15, flowmotion.Camera(100, 100, 0, 0))


def test_depth_needs_translation(plan, rng):
    flow, _ = translation_flow(plan, rng)
    rot = plan.estimate(flow, method="bh-rotation")
    with pytest.raises(ValueError, match="no translation"):
        plan.depth(flow, rot)
    with pytest.raises(TypeError):
        plan.depth(flow, "motion")


def test_closed_objects_refuse_work(ctx, rng):
    p = ctx.plan(40, 30, flowmotion.Camera(50, 55, 19.5, 14.5))
    flow, _ = translation_flow(p, rng)
    p.close()
    p.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        p.estimate(flow)
    c = flowmotion.Context()
    q = c.plan(40, 30, flowmotion.Camera(50, 55, 19.5, 14.5))
    c.close()  # closes its plans first
    with pytest.raises(ValueError, match="closed"):
        q.estimate(flow)
    with pytest.raises(ValueError, match="closed"):
        c.plan(40, 30, flowmotion.Camera(50, 55, 19.5, 14.5))


def test_garbage_collection_releases(ctx, rng):
    for _ in range(20):
        p = ctx.plan(40, 30, flowmotion.Camera(50, 55, 19.5, 14.5))
        del p
    gc.collect()


def test_device_selection_errors():
    with pytest.raises(flowmotion.NoDeviceError, match="no-such-device"):
        flowmotion.Context("no-such-device")
    with pytest.raises(TypeError):
        flowmotion.Context(device=1.5)


def test_no_opencl_platform_names_the_package(tmp_path):
    """With no ICD registered, the error says what to install."""
    code = textwrap.dedent("""
        import flowmotion
        try:
            flowmotion.Context()
        except flowmotion.NoDeviceError as e:
            print("CODE", e.code)
            print(e)
    """)
    env = dict(os.environ, OCL_ICD_VENDORS=str(tmp_path), OCL_ICD_FILENAMES="")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert "CODE 6" in out.stdout, out.stdout + out.stderr
    assert "pocl-opencl-icd" in out.stdout
