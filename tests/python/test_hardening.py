"""Hardening of the Python binding (issue 7): threads and the GIL, driver
faults, arrays freed or resized around a plan, Ctrl-C during a batch.
The C side of the same (soak, threads, fault injection) is in tests/c."""
import gc
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import weakref

import numpy as np
import pytest

import flowmotion
import reference as ref
from conftest import CAMERAS


def _field(rng, w, h, cam, T=(0.3, -0.2, 0.9), omega=(0.002, -0.001, 0.003), noise=0.01):
    flow = ref.motion_field(w, h, cam, ref.unit(T), omega, ref.random_depth(rng, w, h))
    return (flow + rng.normal(0, noise, flow.shape)).astype(np.float32)


def _same(a, b):
    return (np.array_equal(a.T, b.T) and np.array_equal(a.omega, b.omega)
            and a.n_valid == b.n_valid and a.flags == b.flags)


# ---- threads ---------------------------------------------------------------
METHODS_T = ("bh-translation", "bh-general", "subspace-whitened", "subspace-optimized",
             "bh-lagrange")


def test_plans_of_one_context_in_parallel_threads(ctx, rng):
    """flowmotion.h: plans of one context may run concurrently on different
    threads. Three plans, three threads, each result equal to the
    single-threaded one."""
    jobs = []
    for w, h, cam in CAMERAS:
        plan = ctx.plan(w, h, cam)
        fields = [_field(rng, w, h, cam, T=(0.3 - 0.2 * k, -0.2, 0.9)) for k in range(3)]
        want = [[plan.estimate(f, method=m) for m in METHODS_T] for f in fields]
        jobs.append((plan, fields, want))
    errors, barrier = [], threading.Barrier(len(jobs))

    def work(plan, fields, want):
        try:
            barrier.wait()
            for _ in range(4):
                for f, wf in zip(fields, want):
                    for m, wm in zip(METHODS_T, wf):
                        got = plan.estimate(f, method=m)
                        if not _same(got, wm):
                            errors.append(f"{plan}: {m} differs from the single-threaded result")
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(repr(exc))

    threads = [threading.Thread(target=work, args=j) for j in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    for plan, _, _ in jobs:
        plan.close()


def test_one_plan_shared_by_threads_is_serialised(ctx, rng):
    """One plan used from two threads at once: the binding's per-plan lock
    serialises them (the C rule: one plan, one thread at a time)."""
    w, h, cam = CAMERAS[0]
    fields = [_field(rng, w, h, cam, T=(0.1 * k, 0.2, 0.9)) for k in range(4)]
    with ctx.plan(w, h, cam) as plan:
        want = [plan.estimate(f, method="bh-general") for f in fields]
        bad = []

        def work():
            for _ in range(10):
                for f, wm in zip(fields, want):
                    if not _same(plan.estimate(f, method="bh-general"), wm):
                        bad.append(1)

        threads = [threading.Thread(target=work) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not bad


def test_the_gil_is_released_during_c_calls(ctx, rng):
    """cffi (API mode) releases the GIL around every C call: while one
    thread is inside a ~0.3 s batch call, another keeps running Python.
    With the GIL held, no Python bytecode of the other thread could run in
    the middle of the call."""
    w, h = 320, 240
    cam = flowmotion.Camera.from_fov(w, h, 60)
    flows = np.stack([_field(rng, w, h, cam) for _ in range(4)])
    flows = np.concatenate([flows] * 10)  # 40 fields: one C call
    with ctx.plan(w, h, cam) as plan:
        plan.estimate_many(flows[:2], method="bh-general")  # warm-up
        span = {}

        def work():
            span["start"] = time.perf_counter()
            span["result"] = plan.estimate_many(flows, method="bh-general")
            span["end"] = time.perf_counter()

        ticks = []
        t = threading.Thread(target=work)
        t.start()
        while t.is_alive():
            ticks.append(time.perf_counter())
            time.sleep(0.001)
        t.join()
    start, end = span["start"], span["end"]
    mid = [x for x in ticks if start + 0.25 * (end - start) < x < start + 0.75 * (end - start)]
    assert len(span["result"]) == 40
    assert mid, (f"the main thread did not run during the middle half of a "
                 f"{end - start:.3f} s C call: the GIL was held")


# ---- arrays around a plan ------------------------------------------------------
def test_plan_keeps_no_reference_to_arrays(ctx, rng):
    """Input arrays are only read during the call: afterwards nothing refers
    to them (weakref dies, refcount unchanged, resize allowed)."""
    w, h, cam = CAMERAS[0]
    with ctx.plan(w, h, cam) as plan:
        flow = _field(rng, w, h, cam)
        mask = np.ones((h, w), bool)
        block = np.stack([flow, flow])
        before = sys.getrefcount(flow), sys.getrefcount(mask), sys.getrefcount(block)
        m = plan.estimate(flow, method="bh-general", mask=mask)
        plan.estimate(flow, method="bh-general", robust="huber")
        plan.depth(flow, m, mask=mask)
        plan.moments(flow, mask=mask)
        plan.rotation_given(flow, m.T, mask=mask)
        plan.estimate_many(block, method="bh-translation")
        plan.estimate_many(iter([flow, flow]), method="subspace-biased")
        assert (sys.getrefcount(flow), sys.getrefcount(mask), sys.getrefcount(block)) == before
        alive = weakref.ref(flow)
        del flow, block
        gc.collect()
        assert alive() is None
        # a new array where the old one was: the plan reads only what it is given
        again = _field(np.random.default_rng(1), w, h, cam)
        assert plan.estimate(again, method="bh-general").n_valid == w * h


def test_array_resized_after_use_is_refused_cleanly(ctx, rng):
    """An array resized (in place, which needs no other reference to it)
    after a call: the plan refuses the new shape with a ValueError naming
    both shapes, and keeps working."""
    w, h, cam = CAMERAS[0]
    with ctx.plan(w, h, cam) as plan:
        flow = _field(rng, w, h, cam)
        want = plan.estimate(flow.copy(), method="bh-general")
        assert _same(plan.estimate(flow, method="bh-general"), want)
        flow.resize((h // 2, w, 2), refcheck=True)  # would raise if anything held it
        with pytest.raises(ValueError) as info:
            plan.estimate(flow, method="bh-general")
        msg = str(info.value)
        del info  # its traceback's frames refer to the array
        assert f"({h // 2}, {w}, 2)" in msg and f"({h}, {w}, 2)" in msg
        flow.resize((h, w, 2), refcheck=True)
        flow[:] = _field(np.random.default_rng(2), w, h, cam)
        assert plan.estimate(flow, method="bh-general").n_valid == w * h


def test_buffer_of_a_bytearray_is_released(ctx, rng):
    """A flow viewing a bytearray: once the view is gone the bytearray can
    grow again (the plan holds no buffer export)."""
    w, h, cam = CAMERAS[0]
    raw = bytearray(_field(rng, w, h, cam).tobytes())
    with ctx.plan(w, h, cam) as plan:
        view = np.frombuffer(raw, np.float32).reshape(h, w, 2)
        plan.estimate(view, method="bh-translation")
        plan.estimate_many(iter([view]), method="bh-translation")
        with pytest.raises(BufferError):
            raw.extend(b"\0" * 8)  # the view still exports it: Python refuses
        del view
        raw.extend(b"\0" * 8)      # nothing else does
        assert len(raw) == w * h * 8 + 8


# ---- driver faults -----------------------------------------------------------
def _restore(name, value):
    if value is None:
        os.environ.pop(name, None)
    else:
        os.environ[name] = value


def test_kernel_build_failure_then_usable(rng):
    """A failing kernel compilation (bad FLOWMOTION_CL_OPTIONS) raises
    BuildError with the compiler log; the next Context works."""
    saved = os.environ.get("FLOWMOTION_CL_OPTIONS")
    os.environ["FLOWMOTION_CL_OPTIONS"] = "-DFM_BLOCK=not_a_number"
    try:
        with pytest.raises(flowmotion.BuildError, match="build log") as info:
            flowmotion.Context()
        assert info.value.code == 8 and info.value.cl_code == -11
    finally:
        _restore("FLOWMOTION_CL_OPTIONS", saved)
    w, h, cam = CAMERAS[0]
    with flowmotion.Context() as c, c.plan(w, h, cam) as plan:
        assert plan.estimate(_field(rng, w, h, cam), method="bh-general").n_valid == w * h


def test_unknown_device_then_usable(rng):
    saved = os.environ.get("FLOWMOTION_DEVICE")
    try:
        for spec, text in (("no-such-device-xyz", "no-such-device-xyz"), ("99", "out of range")):
            os.environ["FLOWMOTION_DEVICE"] = spec
            with pytest.raises(flowmotion.NoDeviceError, match=text):
                flowmotion.Context()
        with pytest.raises(flowmotion.NoDeviceError):
            flowmotion.Context(device="also-not-a-device")
    finally:
        _restore("FLOWMOTION_DEVICE", saved)
    with flowmotion.Context() as c:
        assert c.device_name


def test_no_opencl_platform_in_a_subprocess():
    """No OpenCL driver at all (the ICD loader finds no vendor file): a
    NoDeviceError naming the Debian package to install."""
    code = textwrap.dedent("""
        import flowmotion
        try:
            flowmotion.Context()
        except flowmotion.NoDeviceError as exc:
            print("NoDeviceError", exc.code, str(exc))
    """)
    env = dict(os.environ, OCL_ICD_VENDORS="/nonexistent-flowmotion-test",
               OPENCL_VENDOR_PATH="/nonexistent-flowmotion-test")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("NoDeviceError 6 "), out.stdout
    assert "pocl-opencl-icd" in out.stdout


def test_out_of_memory_plan_then_usable(ctx, rng):
    """A plan larger than the device can allocate: MemoryError, and the
    context still makes working plans."""
    cam = flowmotion.Camera(1000.0, 1000.0, 0.0, 0.0)
    with pytest.raises(MemoryError, match="exceed"):
        ctx.plan((1 << 16) - 1, 1 << 15, cam)
    w, h, cam = CAMERAS[1]
    with ctx.plan(w, h, cam) as plan:
        assert plan.estimate(_field(rng, w, h, cam), method="bh-translation").n_valid == w * h


# ---- stopping a batch ----------------------------------------------------------
def _fields(n, w, h, cam, seed=5):
    rng = np.random.default_rng(seed)
    base = [_field(rng, w, h, cam, T=(0.2 * k - 0.3, 0.1, 0.9)) for k in range(4)]
    return [base[i % 4] for i in range(n)]


def test_keyboard_interrupt_from_the_iterator(ctx):
    """Ctrl-C while the iterator of estimate_many produces fields: the
    KeyboardInterrupt propagates with .index and .completed like any other
    failure (the fields produced before it are estimated, none dropped), the
    completed results are right, the plan works afterwards."""
    w, h, cam = CAMERAS[0]
    fields = _fields(100, w, h, cam)
    with ctx.plan(w, h, cam) as plan:
        want = plan.estimate_many(np.stack(fields), method="bh-general")

        def produce():
            for i, f in enumerate(fields):
                if i == 37:
                    raise KeyboardInterrupt
                yield f

        with pytest.raises(KeyboardInterrupt) as info:
            plan.estimate_many(produce(), method="bh-general", chunk=8)
        exc = info.value
        assert exc.index == len(exc.completed) == 37  # every field before 37 (issue 10)
        assert all(_same(a, b) for a, b in zip(exc.completed, want))
        assert _same(plan.estimate(fields[0], method="bh-general"), want[0])


def test_bad_field_in_an_iterator_keeps_the_fields_before_it(ctx):
    """A field of the wrong shape in an iterator: the ValueError names it
    by .index, and .completed holds every field before it (the valid part
    of its chunk included)."""
    w, h, cam = CAMERAS[0]
    fields = _fields(30, w, h, cam)
    fields[19] = fields[19][:-1]
    with ctx.plan(w, h, cam) as plan:
        want = plan.estimate_many(np.stack(fields[:19]), method="bh-translation")
        with pytest.raises(ValueError, match="shape") as info:
            plan.estimate_many(iter(fields), method="bh-translation", chunk=8)
        assert info.value.index == 19
        assert len(info.value.completed) == 19
        assert all(_same(a, b) for a, b in zip(info.value.completed, want))


CHILD = textwrap.dedent("""
    import json, signal, sys, time
    import numpy as np
    import flowmotion
    w, h = 32, 24
    cam = flowmotion.Camera(40.0, 42.0, 15.5, 11.0)
    rng = np.random.default_rng(3)
    base = [rng.normal(0, 1, (h, w, 2)).astype(np.float32) for _ in range(5)]
    with flowmotion.Context() as ctx, ctx.plan(w, h, cam) as plan:
        want = [plan.estimate(b, method="bh-translation") for b in base]
        def fields():
            i = 0
            while True:
                if i == 200:
                    print("running", flush=True)
                yield base[i % 5]
                i += 1
        try:
            plan.estimate_many(fields(), method="bh-translation", chunk=16)
            print(json.dumps({"error": "the batch was not interrupted"}))
        except KeyboardInterrupt as exc:
            done = exc.completed
            ok = all(np.array_equal(m.T, want[i % 5].T) for i, m in enumerate(done))
            after = plan.estimate(base[1], method="bh-translation")
            print(json.dumps({"index": exc.index, "completed": len(done), "correct": ok,
                              "usable": bool(np.array_equal(after.T, want[1].T))}), flush=True)
""")


def test_sigint_during_a_long_batch_in_a_subprocess():
    """A real SIGINT (Ctrl-C) at a random point of an endless batch, in a
    child process: KeyboardInterrupt with .index == len(.completed), every
    completed result right, the plan usable afterwards."""
    proc = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "running", line + proc.stderr.read()
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert "error" not in result, result
    assert result["index"] == result["completed"] >= 200
    assert result["correct"] and result["usable"]
