"""Plan.estimate_many: batched results equal single calls; iterators;
failures report where they stopped and keep what finished."""
import numpy as np
import pytest

import flowmotion
import reference as ref
from conftest import CAMERAS


def fields(rng, w, h, cam, n):
    out = []
    for i in range(n):
        T = ref.unit((0.1 * (i % 5) - 0.2, 0.05 * (i % 3), 1.0))
        out.append(ref.motion_field(w, h, cam, T, (0.001, 0, 0.002), ref.random_depth(rng, w, h)))
    return np.stack(out).astype(np.float32)


@pytest.mark.parametrize("method", ["bh-translation", "bh-general", "subspace-whitened"])
def test_batch_equals_single(ctx, rng, method):
    w, h, cam = CAMERAS[0]
    block = fields(rng, w, h, cam, 12)
    with ctx.plan(w, h, cam) as plan:
        many = plan.estimate_many(block, method=method)
        for f, m in zip(block, many):
            one = plan.estimate(f, method=method)
            np.testing.assert_array_equal(one.T, m.T)
            np.testing.assert_array_equal(one.omega, m.omega)
        # an iterator of fields, in chunks, with masks
        masks = np.ones((12, h, w), bool)
        masks[:, :5, :9] = False
        it = plan.estimate_many((f for f in block), method=method,
                                masks=(m for m in masks), chunk=5)
        ref_masked = [plan.estimate(f, method=method, mask=m) for f, m in zip(block, masks)]
        assert [m.T.tolist() for m in it] == [m.T.tolist() for m in ref_masked]


def test_batch_failure_keeps_completed(ctx, rng):
    w, h, cam = CAMERAS[0]
    block = fields(rng, w, h, cam, 8)
    block[5] = np.nan
    with ctx.plan(w, h, cam) as plan:
        with pytest.raises(flowmotion.NoValidPixelsError, match="field 5") as info:
            plan.estimate_many(block)
        assert info.value.index == 5
        assert len(info.value.completed) == 5
        with pytest.raises(flowmotion.NoValidPixelsError) as info:
            plan.estimate_many(iter(block), chunk=3)
        assert info.value.index == 5 and len(info.value.completed) == 5


def test_batch_bad_input(ctx, rng):
    w, h, cam = CAMERAS[0]
    with ctx.plan(w, h, cam) as plan:
        with pytest.raises(ValueError, match="shape"):
            plan.estimate_many(np.zeros((3, h, w + 1, 2), np.float32))
        with pytest.raises(TypeError, match="floating"):
            plan.estimate_many(np.zeros((3, h, w, 2), np.int16))
        with pytest.raises(ValueError, match="masks must have shape"):
            plan.estimate_many(np.zeros((3, h, w, 2)), masks=np.ones((2, h, w), bool))
        assert plan.estimate_many(np.zeros((0, h, w, 2), np.float32)) == []


def _same(a, b):
    return (np.array_equal(a.T, b.T) and np.array_equal(a.omega, b.omega)
            and a.n_valid == b.n_valid and a.flags == b.flags and a.residual == b.residual)


def _noisy(rng, w, h, cam, n, outliers=True):
    """General-motion fields with noise and (outliers) a moving object."""
    out = []
    for i in range(n):
        T = ref.unit((0.3 * np.sin(i), 0.2, 1.0))
        f = ref.motion_field(w, h, cam, T, (0.002, -0.001, 0.001 * i),
                             ref.random_depth(rng, w, h))
        f = f + rng.normal(0, 0.02, f.shape)
        if outliers:
            f[10:22, 20:36] += (3.0, -2.0)   # an independently moving object
        out.append(f)
    return np.stack(out).astype(np.float32)


@pytest.mark.parametrize("robust", ["cauchy", "huber", "tukey"])
def test_batch_robust_equals_single(ctx, rng, robust):
    """estimate_many(robust=...) is fm_plan_estimate_robust per field: the
    Motions and their weights equal single calls, arrays or iterators, with
    per-field masks or one mask for all."""
    w, h, cam = CAMERAS[0]
    block = _noisy(rng, w, h, cam, 5)
    one = np.ones((h, w), bool)
    one[:, :4] = False
    masks = np.ones((5, h, w), bool)
    masks[2, 30:, :] = False
    with ctx.plan(w, h, cam) as plan:
        for method in ("bh-general", "subspace-whitened"):
            want = [plan.estimate(f, method=method, robust=robust) for f in block]
            for got in (plan.estimate_many(block, method=method, robust=robust),
                        plan.estimate_many(iter(block), method=method, robust=robust, chunk=2)):
                assert len(got) == 5
                for a, b in zip(got, want):
                    assert _same(a, b) and np.array_equal(a.weights, b.weights)
                assert all(m.weights is not got[0].weights for m in got[1:])
            want = [plan.estimate(f, method=method, robust=robust, mask=one) for f in block]
            got = plan.estimate_many(block, method=method, robust=robust, mask=one)
            assert all(_same(a, b) and np.array_equal(a.weights, b.weights)
                       for a, b in zip(got, want))
            want = [plan.estimate(f, method=method, robust=robust, mask=m)
                    for f, m in zip(block, masks)]
            got = plan.estimate_many(iter(block), method=method, robust=robust,
                                     masks=iter(masks), chunk=3)
            assert all(_same(a, b) and np.array_equal(a.weights, b.weights)
                       for a, b in zip(got, want))
        # the robust weights reject the moving object
        m = plan.estimate_many(block[:1], method="bh-general", robust=robust)[0]
        assert m.weights[12:20, 22:34].mean() < 0.5 < m.weights[30:, :].mean()


@pytest.mark.parametrize("method", ["bh-translation", "bh-general", "subspace-biased"])
def test_batch_one_mask_for_all(ctx, rng, method):
    w, h, cam = CAMERAS[0]
    block = _noisy(rng, w, h, cam, 11, outliers=False)
    one = np.ones((h, w), np.uint8)
    one[:12, :] = 0
    with ctx.plan(w, h, cam) as plan:
        want = [plan.estimate(f, method=method, mask=one) for f in block]
        assert want[0].n_valid == (h - 12) * w
        for got in (plan.estimate_many(block, method=method, mask=one),
                    plan.estimate_many(block, method=method, mask=one, chunk=4),
                    plan.estimate_many(iter(block), method=method, mask=one.astype(bool),
                                       chunk=4),
                    flowmotion.estimate_many(block, cam, method=method, mask=one)):
            assert len(got) == 11 and all(_same(a, b) for a, b in zip(got, want))


def test_batch_robust_and_mask_failures_keep_their_place(ctx, rng):
    w, h, cam = CAMERAS[0]
    block = _noisy(rng, w, h, cam, 8)
    block[5] = np.nan
    one = np.ones((h, w), bool)
    with ctx.plan(w, h, cam) as plan:
        want = [plan.estimate(f, method="bh-general", robust="tukey") for f in block[:5]]
        for flows, chunk in ((block, 64), (iter(block), 3), (iter(block), 1)):
            with pytest.raises(flowmotion.NoValidPixelsError) as info:
                plan.estimate_many(flows, method="bh-general", robust="tukey", chunk=chunk)
            exc = info.value
            assert exc.index == 5 and len(exc.completed) == 5
            assert str(exc).startswith("field 5 of the batch: ")
            assert all(_same(a, b) and np.array_equal(a.weights, b.weights)
                       for a, b in zip(exc.completed, want))
        # the batched C call numbers the fields of each chunk from 0: the
        # message gives the position in the whole input
        with pytest.raises(flowmotion.NoValidPixelsError) as info:
            plan.estimate_many(iter(block), method="bh-general", mask=one, chunk=3)
        assert info.value.index == 5 and str(info.value).startswith("field 5 of the batch")
        with pytest.raises(flowmotion.NoValidPixelsError) as info:
            plan.estimate_many(block.astype(np.float64), mask=one, chunk=4)
        assert info.value.index == 5 and str(info.value).startswith("field 5 of the batch")
        assert len(info.value.completed) == 5


def test_batch_mask_arguments(ctx, rng):
    w, h, cam = CAMERAS[0]
    block = _noisy(rng, w, h, cam, 3, outliers=False)
    with ctx.plan(w, h, cam) as plan:
        cases = [
            (dict(mask=np.ones((h, w), bool), masks=np.ones((3, h, w), bool)), ValueError,
             "give mask= (one (height, width) mask for every field) or masks= (one per "
             "field), not both"),
            (dict(mask=np.ones((3, h, w), bool)), ValueError,
             f"mask must have shape ({h}, {w})"),
            (dict(mask=np.ones((h, w), np.float32)), TypeError, "mask must be boolean"),
            (dict(robust="cauchy", method="auto"), flowmotion.InvalidArgumentError,
             "method 'auto' is robust by construction"),
            (dict(robust="Tukey", method="bh-general"), ValueError, "robust must be None"),
        ]
        for kw, exc, words in cases:
            for flows in (block, iter(block)):
                with pytest.raises(exc) as info:
                    plan.estimate_many(flows, **kw)
                assert words in str(info.value), str(info.value)
                assert info.value.index == 0 and info.value.completed == []


@pytest.mark.parametrize("container", ["list", "generator"])
def test_batch_masks_list_with_none_entries(ctx, rng, container):
    """masks= as a list (or iterator) holding None for "every pixel": a
    chunk of them was stacked into an object array whose pointers C read as
    mask bytes (n_valid 17-47 of 57, different each run; found by fuzz_py).
    None means every pixel, beside a real mask in the same chunk too."""
    w, h, cam = CAMERAS[0]
    flows = fields(rng, w, h, cam, 3)
    half = np.ones((h, w), np.uint8)
    half[:, : w // 2] = 0
    masks = [None, half, None]
    with ctx.plan(w, h, cam) as plan:
        arg = list(flows) if container == "list" else iter(list(flows))
        marg = masks if container == "list" else iter(masks)
        for chunk in (1, 2, 3):
            if container == "generator":
                arg, marg = iter(list(flows)), iter(masks)
            out = plan.estimate_many(arg, method="bh-general", masks=marg, chunk=chunk)
            assert [m.n_valid for m in out] == [w * h, int(half.sum()), w * h]
            for m, f, mk in zip(out, flows, masks):
                assert _same(m, plan.estimate(f, method="bh-general", mask=mk))
        out = plan.estimate_many(list(flows), method="bh-general", masks=[None] * 3, chunk=2)
        assert [m.n_valid for m in out] == [w * h] * 3
