"""Python object lifetimes and threads (issue 10, section 2): copies and
pickles of objects owning device buffers, the plan caches under threads,
close() during a call, objects freed when dropped (no reference cycle),
fork(), and estimate_many over a failing iterator. The crash cases run in a
subprocess whose exit status is checked (a SIGSEGV or a hang is a failure,
not a dead test run)."""
import copy
import gc
import os
import pickle
import subprocess
import sys
import textwrap
import threading
import weakref

import numpy as np
import pytest

import flowmotion
import flowmotion.flow as fmflow
from conftest import CAMERAS
from test_hardening import _field, _same

HERE = os.path.dirname(os.path.abspath(__file__))


def run_child(code, timeout=180, env=None):
    """Run ``code`` in a fresh interpreter; the CompletedProcess. A hang is
    a test failure (TimeoutExpired), a signal a negative returncode."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout, cwd=HERE,
                          env=dict(os.environ, **(env or {})))


# ---- copy and pickle -----------------------------------------------------------
def _handles(ctx):
    w, h, cam = CAMERAS[0]
    return [("Context", ctx), ("Plan", ctx.plan(w, h, cam)),
            ("FlowPlan", fmflow.FlowPlan(ctx, 32, 24))]


@pytest.mark.parametrize("how", ["copy", "deepcopy", "pickle"])
def test_copy_and_pickle_of_handles_raise_type_error(ctx, how):
    """A Context, Plan or FlowPlan owns device buffers: a copy would share
    (and double-free) them, so copy, deepcopy and pickle raise TypeError
    saying why and what to do instead."""
    do = {"copy": copy.copy, "deepcopy": copy.deepcopy,
          "pickle": lambda o: pickle.dumps(o, protocol=pickle.HIGHEST_PROTOCOL)}[how]
    for name, obj in _handles(ctx):
        with pytest.raises(TypeError, match=f"cannot (copy|pickle) a flowmotion.{name}") as info:
            do(obj)
        assert "device" in str(info.value), str(info.value)
        if name != "Context":
            obj.close()


def test_camera_and_motion_copy_and_pickle(ctx, rng):
    """Values without device state stay copyable and picklable."""
    w, h, cam = CAMERAS[1]
    with ctx.plan(w, h, cam) as plan:
        m = plan.estimate(_field(rng, w, h, cam), method="bh-general")
    for obj in (cam, m):
        for back in (copy.copy(obj), copy.deepcopy(obj), pickle.loads(pickle.dumps(obj))):
            assert type(back) is type(obj)
    assert pickle.loads(pickle.dumps(cam)) == cam
    back = pickle.loads(pickle.dumps(m))
    assert _same(back, m) and back.method == m.method


def test_copy_then_close_then_use_the_original_in_a_subprocess():
    """The crash of issue 10: copy.copy(plan), close the copy, use the
    original (SIGSEGV before). Now the copy is refused and the original is
    untouched; likewise for a Context and a FlowPlan."""
    out = run_child("""
        import copy, numpy as np, flowmotion, flowmotion.flow as fmflow
        cam = flowmotion.Camera(40.0, 42.0, 15.5, 11.0)
        flow = np.random.default_rng(1).normal(0, 1, (24, 32, 2)).astype(np.float32)
        frame = np.random.default_rng(2).random((24, 32)).astype(np.float32)
        ctx = flowmotion.Context()
        plan = ctx.plan(32, 24, cam)
        fp = fmflow.FlowPlan(ctx, 32, 24)
        refused = 0
        for obj in (plan, fp, ctx):
            try:
                dup = copy.copy(obj)
            except TypeError:
                refused += 1
            else:
                dup.close()
        plan.estimate(flow)
        fp.run(frame, frame)
        ctx.plan(32, 24, cam).estimate(flow)
        print("refused", refused)
    """)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "refused 3" in out.stdout


# ---- dropped objects are freed at once -------------------------------------------
def test_dropped_objects_are_freed_without_the_cycle_collector(ctx):
    """Plan -> Context is the only link (the context's set of plans is weak):
    the last reference gone, the object is gone, gc disabled."""
    w, h, cam = CAMERAS[0]
    gc.collect()
    gc.disable()
    try:
        c = flowmotion.Context()
        p = c.plan(w, h, cam)
        fp = fmflow.FlowPlan(c, 32, 24)
        p.estimate(_field(np.random.default_rng(0), w, h, cam))
        alive_c, alive_p, alive_fp = weakref.ref(c), weakref.ref(p), weakref.ref(fp)
        del c
        assert alive_c() is not None  # the plans keep their context alive
        del p
        assert alive_p() is None
        assert alive_c() is not None  # the flow plan still does
        del fp
        assert alive_fp() is None and alive_c() is None
        # a plan of the shared context, closed or not
        for close in (False, True):
            q = ctx.plan(w, h, cam)
            if close:
                q.close()
            alive = weakref.ref(q)
            del q
            assert alive() is None
    finally:
        gc.enable()


@pytest.mark.parametrize("where", ["iterator", "shape"])
def test_failed_calls_leave_no_cycle(ctx, where):
    """Found by the fuzzer: a field the iterator could not give (or of the
    wrong shape) waited in the generator of estimate_many, whose traceback
    referred back to the generator's frame; when the block before it failed
    in C, that cycle kept the plan alive until the cycle collector ran. Every
    failing call must leave the plan freeable by reference counting."""
    w, h, cam = CAMERAS[0]
    good = _field(np.random.default_rng(9), w, h, cam)
    zero = np.zeros((h, w, 2), np.float32)  # DegenerateError in C (bh-translation)

    def items():
        yield good
        yield zero
        if where == "iterator":
            raise Boom("item 2")
        yield good[:-1]

    gc.collect()
    gc.disable()
    try:
        plan = ctx.plan(w, h, cam)
        alive = weakref.ref(plan)
        with pytest.raises(flowmotion.DegenerateError) as info:
            plan.estimate_many(items(), method="bh-translation", chunk=8)
        assert info.value.index == 1 and len(info.value.completed) == 1
        for call in (lambda: plan.estimate(zero, method="bh-translation"), lambda: plan.estimate(good[:-1]),
                     lambda: plan.estimate_many(iter([good, good[:-1]])),
                     lambda: plan.depth(good[:-1], info.value.completed[0]),
                     lambda: plan.estimate(good, method="nope")):
            with pytest.raises((ValueError, flowmotion.FlowmotionError)):
                call()
        del info, plan
        assert alive() is None
    finally:
        gc.enable()


def test_dropped_plans_release_their_memory_at_once_in_a_subprocess():
    """300 dropped 640 x 480 plans took RSS from 110 to 470 MB (freed only
    by the cycle collector). With gc disabled, 100 plans made, used and
    dropped without close() leave the heap in use (glibc mallinfo2: what is
    malloc'ed and not freed; measured 16 MB per used 640 x 480 plan, most of
    it never touched, which is why RSS alone hides such a leak: a few MB
    over 100 plans) where 10 warm-up plans put it. A leak would add 1.6 GB;
    the bound is one plan's worth."""
    out = run_child("""
        import ctypes, gc, numpy as np, flowmotion
        class Mallinfo2(ctypes.Structure):
            _fields_ = [(name, ctypes.c_size_t) for name in
                        "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks "
                        "fordblks keepcost".split()]
        libc = ctypes.CDLL("libc.so.6")
        libc.mallinfo2.restype = Mallinfo2
        def heap_mb():
            m = libc.mallinfo2()
            return (m.uordblks + m.hblkhd) / 2 ** 20
        gc.disable()
        cam = flowmotion.Camera(554.3, 554.3, 319.5, 239.5)
        flow = np.random.default_rng(0).normal(0, 1, (480, 640, 2)).astype(np.float32)
        ctx = flowmotion.Context()
        for i in range(110):
            if i == 10:
                base = heap_mb()
            plan = ctx.plan(640, 480, cam)
            plan.estimate(flow, method="bh-general")
            del plan
        print("growth", heap_mb() - base, "collected", gc.collect())
    """)
    assert out.returncode == 0, out.stderr[-3000:]
    words = out.stdout.split()
    growth = float(words[words.index("growth") + 1])
    assert growth < 16, out.stdout


# ---- close() from another thread ---------------------------------------------------
CLOSE_RACE = """
    import random, sys, threading, time
    import numpy as np
    import flowmotion, flowmotion.flow as fmflow
    WHAT = sys.argv[1]
    rng = np.random.default_rng(4)
    cam = flowmotion.Camera(60.0, 60.0, 31.5, 23.5)
    flow = rng.normal(0, 1, (48, 64, 2)).astype(np.float32)
    frame0, frame1 = rng.random((48, 64)), rng.random((48, 64))
    random.seed(5)
    shared = flowmotion.Context()
    calls = refused = 0
    for rep in range(int(sys.argv[2])):
        ctx = flowmotion.Context() if WHAT == "context" else shared
        plan = ctx.plan(64, 48, cam)
        fp = fmflow.FlowPlan(ctx, 64, 48, levels=1, iterations=5, warps=1)
        started = threading.Event()
        errors = []
        def work(obj):
            global calls, refused
            try:
                while True:
                    started.set()
                    if obj is plan:
                        obj.estimate(flow, method=random.choice(
                            ["bh-translation", "bh-general", "subspace-optimized"]))
                    else:
                        obj.run(frame0, frame1)
                    calls += 1
            except ValueError as exc:
                if "closed" not in str(exc):
                    errors.append(repr(exc))
                refused += 1
            except BaseException as exc:
                errors.append(repr(exc))
        threads = [threading.Thread(target=work, args=(o,)) for o in (plan, fp)]
        for t in threads:
            t.start()
        started.wait()
        time.sleep(random.uniform(0, 0.004))
        if WHAT == "context":
            ctx.close()
        else:
            plan.close()
            fp.close()
        for t in threads:
            t.join(60)
            assert not t.is_alive(), "a call hung after close()"
        assert not errors, errors
        try:
            plan.estimate(flow)
        except ValueError as exc:
            assert str(exc) == "this Plan is closed", exc
        else:
            raise AssertionError("a closed plan estimated")
    shared.close()
    print("ok", calls, refused)
"""


@pytest.mark.parametrize("what", ["plan", "context"])
def test_close_from_another_thread_during_calls_in_a_subprocess(what):
    """Plan.close() / Context.close() while other threads are inside
    estimate and FlowPlan.run (SIGSEGV in 3-5 of 6 runs before): close()
    waits for the call in flight, later calls raise ValueError. Many
    repetitions at random moments; the child's exit status must be 0."""
    reps = "40" if what == "plan" else "12"
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(CLOSE_RACE), what, reps],
                          capture_output=True, text=True, timeout=300, cwd=HERE)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-3000:]}"
    words = proc.stdout.split()
    assert words[0] == "ok" and int(words[2]) == 2 * int(reps), proc.stdout


# ---- the plan caches under threads ----------------------------------------------------
CACHE_RACE = """
    import threading
    import numpy as np
    import flowmotion, flowmotion.flow as fmflow
    rng = np.random.default_rng(6)
    big = rng.normal(0, 1, (96, 128, 2)).astype(np.float32)
    small = rng.normal(0, 1, (24, 32, 2)).astype(np.float32)
    frames = [rng.random((96, 128)).astype(np.float32) for _ in range(2)]
    cams = [flowmotion.Camera(40.0 + k, 41.0, 15.5, 11.5) for k in range(12)]   # > 8
    alphas = [0.1 + 0.05 * k for k in range(7)]                                 # > 4
    errors, counts = [], [0, 0]
    stop = threading.Event()
    def slow():
        # long calls, always on the same plan: the other thread's misses make
        # it the least recently used entry while this thread is inside it
        try:
            for i in range(16):
                if i % 2:
                    m = flowmotion.estimate(big, cams[0], method="bh-ml2")
                    assert m.n_valid == 96 * 128
                else:
                    f = fmflow.horn_schunck(frames[0], frames[1], alpha=alphas[0], levels=2)
                    assert f.shape == (96, 128, 2)
                counts[0] += 1
        except BaseException as exc:
            errors.append(repr(exc))
        finally:
            stop.set()
    def fast():
        # short calls on 11 other cameras and 6 other option sets: a cache miss
        # (and an eviction) each time.  Bounded: under AddressSanitizer the slow
        # thread takes minutes, and thousands of plans created and freed exhaust
        # the process's memory maps (vm.max_map_count) inside ASan's allocator.
        try:
            i = 0
            while not stop.is_set() and i < 400:
                flowmotion.estimate(small, cams[1 + i % 11], method="bh-translation")
                if i % 4 == 0:
                    fmflow.horn_schunck(frames[0][:24, :32], frames[1][:24, :32], levels=1,
                                        iterations=2, warps=1, alpha=alphas[1 + i % 6])
                i += 1
            counts[1] = i
        except BaseException as exc:
            errors.append(repr(exc))
    threads = [threading.Thread(target=slow), threading.Thread(target=fast)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(240)
        assert not t.is_alive(), "hung"
    assert not errors, errors
    print("ok", counts[0], counts[1])
"""


def test_plan_caches_evict_without_closing_in_a_subprocess():
    """flowmotion.estimate with 12 cameras (cache of 8) and horn_schunck
    with 7 option sets (cache of 4) from two threads: the caches evicted
    and closed a plan the other thread was inside (SIGSEGV). Eviction now
    only drops the cache's reference."""
    proc = run_child(CACHE_RACE, timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-3000:]}"
    words = proc.stdout.split()
    assert words[0] == "ok" and words[1] == "16" and int(words[2]) > 0, proc.stdout


def test_evicted_plan_stays_usable(rng):
    """Deterministic form of the above: a plan taken from the cache and then
    evicted by 8 other cameras is still open and gives the same answer."""
    from flowmotion import _core
    w, h, cam = CAMERAS[0]
    flow = _field(rng, w, h, cam)
    first = flowmotion.estimate(flow, cam, method="bh-general")
    plan = _core._cached_plan(w, h, cam, {})
    for k in range(_core._PLAN_CACHE_SIZE + 1):
        flowmotion.estimate(flow, flowmotion.Camera(cam.fx + 1 + k, cam.fy, cam.cx, cam.cy))
    assert plan not in _core._plan_cache.values()
    assert _same(plan.estimate(flow, method="bh-general"), first)
    f0, f1 = rng.random((24, 32)), rng.random((24, 32))
    want = fmflow.horn_schunck(f0, f1, levels=1, iterations=3, warps=1)
    fp = fmflow._cached_plan(flowmotion.default_context(), 32, 24,
                             dict(fmflow.DEFAULTS, levels=1, iterations=3, warps=1))
    for k in range(fmflow._CACHE_SIZE + 1):
        fmflow.horn_schunck(f0, f1, levels=1, iterations=3, warps=1, alpha=0.2 + 0.01 * k)
    assert fp not in fmflow._cache.values()
    np.testing.assert_array_equal(fp.run(f0, f1), want)


def test_distributed_worker_cache_evicts_without_closing(rng):
    """distributed's per-worker plan cache (8 plans) had the same eviction
    by close(): a task on another thread of the worker lost its plan."""
    from flowmotion import distributed as fmd
    w, h, cam = CAMERAS[0]
    st = fmd._WorkerState()
    key = (None, w, h, (cam.fx, cam.fy, cam.cx, cam.cy), ())
    plan = st.plan(key)
    for k in range(fmd._PLAN_CACHE_SIZE + 1):
        st.plan((None, w, h, (cam.fx + 1 + k, cam.fy, cam.cx, cam.cy), ()))
    assert key not in st.plans
    assert plan.estimate(_field(rng, w, h, cam)).n_valid == w * h
    for ctx in st.contexts.values():
        ctx.close()


# ---- fork -------------------------------------------------------------------------
FORK = """
    import multiprocessing as mp, sys
    import numpy as np
    import flowmotion, flowmotion.flow as fmflow
    cam = flowmotion.Camera(40.0, 42.0, 15.5, 11.0)
    flow = np.random.default_rng(1).normal(0, 1, (24, 32, 2)).astype(np.float32)

    def child(q, plan):
        results = []
        attempts = [
            ("Context", lambda: flowmotion.Context()),
            ("estimate", lambda: flowmotion.estimate(flow, cam)),
            ("horn_schunck", lambda: fmflow.horn_schunck(flow[..., 0], flow[..., 1])),
            ("list_devices", lambda: flowmotion.list_devices()),
        ]
        if plan is not None:
            attempts += [("parent plan", lambda: plan.estimate(flow)),
                         ("parent context", lambda: plan._context.plan(32, 24, cam)),
                         ("parent device_name", lambda: plan._context.device_name)]
        for name, call in attempts:
            try:
                out = call()
                results.append((name, "ok", type(out).__name__))
            except Exception as exc:
                results.append((name, type(exc).__name__, getattr(exc, "code", None),
                                str(exc)))
        if plan is not None:
            plan.close()            # closing in the child must neither hang nor raise
            plan._context.close()
        q.put(results)

    if __name__ == "__main__":
        plan = None
        if sys.argv[1] == "parent-uses-opencl":
            plan = flowmotion.Context().plan(32, 24, cam)
            plan.estimate(flow)
        mpc = mp.get_context("fork")
        q = mpc.Queue()
        p = mpc.Process(target=child, args=(q, plan), daemon=True)  # killed if we give up
        p.start()
        results = q.get(timeout=90)
        p.join(60)
        print(repr(results))
        print("exit", p.exitcode)
        if plan is not None:
            print("parent still works", plan.estimate(flow).n_valid)
"""


@pytest.mark.parametrize("mode", ["parent-uses-opencl", "parent-imports-only"])
def test_fork(tmp_path, mode):
    """A child forked after the parent created a context hung forever in
    fm_plan_create. Now every creation and call in the child raises
    ForkError (code 15) naming the spawn start method, objects inherited
    from the parent too, and closing them is harmless; the parent goes on.
    A child forked before any OpenCL use works normally."""
    script = tmp_path / "fork_case.py"
    script.write_text(textwrap.dedent(FORK))
    proc = subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True,
                          timeout=240, cwd=HERE)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-3000:]}"
    lines = proc.stdout.strip().splitlines()
    results = eval(lines[0])  # noqa: S307 - our own child's repr of tuples
    assert lines[1] == "exit 0", proc.stdout
    if mode == "parent-imports-only":
        # OpenCL was never initialised before the fork: the child works
        assert [r[1] for r in results] == ["ok"] * 4, results
    else:
        assert len(results) == 7
        for r in results:
            assert r[1] == "ForkError" and r[2] == 15, r
            assert "spawn" in r[3], r
        assert lines[2] == "parent still works 768", proc.stdout


# ---- estimate_many over a failing iterator ----------------------------------------
class Boom(Exception):
    pass


@pytest.mark.parametrize("chunk,fail_at", [(3, 5), (3, 3), (3, 0), (1, 4), (4, 8), (8, 5),
                                           (64, 13), (2, 1)])
@pytest.mark.parametrize("which", ["flows", "masks"])
def test_estimate_many_iterator_raising_at_item_k(ctx, chunk, fail_at, which):
    """An iterator (of flows, or of masks) raising at item k: .index == k and
    .completed holds the results of items 0..k-1, none dropped, whatever the
    chunk size (chunk 3, failure at 5 gave .index 3, items 3 and 4 lost)."""
    w, h, cam = CAMERAS[0]
    rng = np.random.default_rng(7)
    fields = [_field(rng, w, h, cam, T=(0.1 * k - 0.5, 0.2, 0.9)) for k in range(16)]
    masks = [rng.random((h, w)) > 0.1 for _ in range(16)]
    with ctx.plan(w, h, cam) as plan:
        want = [plan.estimate(f, method="bh-general", mask=m) for f, m in zip(fields, masks)]

        def items(seq):
            for i, x in enumerate(seq):
                if i == fail_at:
                    raise Boom(f"item {i}")
                yield x

        f_it = items(fields) if which == "flows" else iter(fields)
        m_it = items(masks) if which == "masks" else iter(masks)
        with pytest.raises(Boom) as info:
            plan.estimate_many(f_it, method="bh-general", masks=m_it, chunk=chunk)
        exc = info.value
        assert exc.index == fail_at
        assert len(exc.completed) == fail_at
        assert all(_same(a, b) for a, b in zip(exc.completed, want))


def test_estimate_many_nested_error_gets_its_own_index(ctx):
    """An exception raised by the iterator that already carries .index (from
    an inner estimate_many) is given the outer position."""
    w, h, cam = CAMERAS[0]
    rng = np.random.default_rng(8)
    fields = [_field(rng, w, h, cam) for _ in range(6)]
    with ctx.plan(w, h, cam) as plan:
        def items():
            yield from fields[:4]
            plan.estimate_many(iter([fields[0], fields[0][:-1]]))  # raises index 1

        with pytest.raises(ValueError) as info:
            plan.estimate_many(items(), chunk=3)
        assert info.value.index == 4 and len(info.value.completed) == 4
