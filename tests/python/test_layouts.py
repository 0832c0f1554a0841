"""Flow layouts by name (issue 13, item 5): layout="hw2" (H, W, 2) is the
default, "2hw" (2, H, W) planes as torchvision and scikit-image store them,
order="uv" or "vu"; estimate_many takes "nhw2" / "n2hw". Nothing is guessed
from the shape: the same numbers in another layout give bit-identical
results, and an array of the other layout's shape is refused with a message
naming the layout that reads it."""
import numpy as np
import pytest

import flowmotion
from flowmotion import _core
import reference as ref
from conftest import CAMERAS

W, H, CAM = CAMERAS[0]


def field(rng, T=(0.3, -0.2, 0.9), omega=(0.002, -0.001, 0.003)):
    f = ref.motion_field(W, H, CAM, ref.unit(T), omega, ref.random_depth(rng, W, H))
    return (f + rng.normal(0, 0.01, f.shape)).astype(np.float32)


def planes(flow, order="uv"):
    """(H, W, 2) u, v -> (2, H, W) in `order`, a fresh C-contiguous array."""
    p = np.ascontiguousarray(np.moveaxis(flow, -1, -3))
    return np.ascontiguousarray(p[..., ::-1, :, :]) if order == "vu" else p


def same(a, b):
    return (np.array_equal(a.T, b.T) and np.array_equal(a.omega, b.omega)
            and a.n_valid == b.n_valid and a.flags == b.flags and a.residual == b.residual)


@pytest.mark.parametrize("layout,order", [("hw2", "vu"), ("2hw", "uv"), ("2hw", "vu")])
def test_every_call_reads_the_layout(ctx, rng, layout, order):
    flow = field(rng)
    mask = np.ones((H, W), bool)
    mask[5:20, 10:30] = False   # holes the subspace methods' patches can avoid
    if layout == "2hw":
        other = planes(flow, order)
    else:
        other = np.ascontiguousarray(flow[..., ::-1])  # (H, W, 2) with v first
    with ctx.plan(W, H, CAM) as plan:
        for method in ("bh-translation", "bh-general", "subspace-whitened"):
            want = plan.estimate(flow, method=method, mask=mask)
            got = plan.estimate(other, method=method, mask=mask, layout=layout, order=order)
            assert same(got, want), method
        m = plan.estimate(flow, method="bh-general")
        np.testing.assert_array_equal(plan.depth(other, m, layout=layout, order=order),
                                      plan.depth(flow, m))
        assert same(plan.rotation_given(other, m.T, layout=layout, order=order),
                    plan.rotation_given(flow, m.T))
        a, b = plan.moments(other, layout=layout, order=order), plan.moments(flow)
        assert all(np.array_equal(a[k], b[k]) for k in a)
        r1 = plan.estimate(other, method="bh-general", robust="huber", layout=layout,
                           order=order)
        r2 = plan.estimate(flow, method="bh-general", robust="huber")
        assert same(r1, r2) and np.array_equal(r1.weights, r2.weights)
        # float64 planes are converted too
        got = plan.estimate(other.astype(np.float64), layout=layout, order=order)
        assert same(got, plan.estimate(flow.astype(np.float64)))
    # the module-level function takes the size from the layout's axes
    assert same(flowmotion.estimate(other, CAM, layout=layout, order=order),
                flowmotion.estimate(flow, CAM))


def test_estimate_many_batched_layouts(ctx, rng):
    block = np.stack([field(rng, T=(0.1 * k - 0.3, 0.1, 1.0)) for k in range(7)])
    masks = rng.random((7, H, W)) > 0.1
    with ctx.plan(W, H, CAM) as plan:
        want = plan.estimate_many(block, method="bh-general", masks=masks)
        for layout, order in [("n2hw", "uv"), ("n2hw", "vu"), ("2hw", "vu"), ("nhw2", "vu")]:
            if "2hw" in layout:
                other = planes(block, order)
            else:
                other = np.ascontiguousarray(block[..., ::-1])
            got = plan.estimate_many(other, method="bh-general", masks=masks, layout=layout,
                                     order=order, chunk=3)
            assert all(same(a, b) for a, b in zip(got, want)), (layout, order)
            got = plan.estimate_many(iter(list(other)), method="bh-general", masks=iter(masks),
                                     layout=layout, order=order, chunk=3)
            assert all(same(a, b) for a, b in zip(got, want)), (layout, order)
        got = flowmotion.estimate_many(planes(block, "vu"), CAM, method="bh-general",
                                       masks=masks, layout="n2hw", order="vu")
        assert all(same(a, b) for a, b in zip(got, want))
        got = flowmotion.estimate_many((p for p in planes(block)), CAM, method="bh-general",
                                       masks=masks, layout="2hw")
        assert all(same(a, b) for a, b in zip(got, want))


def test_c_layout_goes_to_c_without_a_copy(ctx, rng):
    """A C-contiguous float32 (H, W, 2) field is passed as it is; a batch
    whose fields are each contiguous (every other field of a block) is read
    in place with a stride, and gives the results of a contiguous copy."""
    flow = field(rng)
    nf = H * W * 2
    with ctx.plan(W, H, CAM) as plan:
        assert plan._flow(flow) is flow
        assert plan._flow(flow.astype(np.float64)) is not flow
        block = np.stack([field(rng, T=(0.1 * k, 0.2, 1.0)) for k in range(8)])
        every_other = block[::2]
        assert _core._field_stride(every_other, nf) == 2 * nf
        assert _core._field_stride(block, nf) == nf
        assert _core._field_stride(block[::-1], nf) is None           # converted instead
        assert _core._field_stride(block.astype(">f4"), nf) is None   # byte-swapped: converted
        assert _core._field_stride(block[:, :, ::2], nf) is None
        # a misaligned buffer (Dask's messages can give one) is copied, not refused
        raw = np.zeros(block.nbytes + 1, np.uint8)
        odd = np.frombuffer(raw[1:].data, np.float32).reshape(block.shape)
        odd[...] = block
        assert not odd.flags.aligned and _core._field_stride(odd, nf) is None
        ms = plan.estimate_many(odd)
        assert all(same(a, b) for a, b in zip(ms, plan.estimate_many(block)))
        assert same(plan.estimate(odd[3]), plan.estimate(block[3]))
        for method in ("bh-translation", "subspace-biased"):
            want = plan.estimate_many(np.ascontiguousarray(every_other), method=method)
            got = plan.estimate_many(every_other, method=method)
            assert all(same(a, b) for a, b in zip(got, want))
            rev = plan.estimate_many(block[::-1], method=method, chunk=3)
            assert all(same(a, b) for a, b in zip(rev, plan.estimate_many(block, method=method)
                                                  [::-1]))


def test_no_guessing_from_the_shape(ctx, rng):
    flow = field(rng)
    with ctx.plan(W, H, CAM) as plan:
        with pytest.raises(ValueError) as info:
            plan.estimate(planes(flow))  # (2, H, W) with the default layout
        msg = str(info.value)
        assert "(height, width, 2) = (48, 64, 2) for layout 'hw2'" in msg
        assert "(2, H, W) arrays take layout='2hw'" in msg
        with pytest.raises(ValueError) as info:
            plan.estimate(flow, layout="2hw")
        assert "(2, height, width) = (2, 48, 64) for layout '2hw'" in str(info.value)
        assert "layout='hw2'" in str(info.value)
        with pytest.raises(ValueError) as info:
            plan.estimate_many(np.stack([flow, flow]), layout="n2hw")
        assert ("(N, 2, height, width) = (N, 2, 48, 64) for layout 'n2hw', got (2, 48, 64, 2); "
                "(N, H, W, 2) arrays take layout='nhw2'") in str(info.value)
        with pytest.raises(ValueError, match="'n2hw' \\(a batch of fields\\) is for "
                                             "estimate_many, one field is '2hw'"):
            plan.estimate(flow, layout="n2hw")
        with pytest.raises(ValueError, match="layout must be one of 'hw2', '2hw'"):
            plan.depth(flow, plan.estimate(flow), layout="HW2")
        with pytest.raises(TypeError, match="layout must be one of"):
            plan.moments(flow, layout=None)
        with pytest.raises(ValueError, match="order must be 'uv'"):
            plan.rotation_given(flow, (0, 0, 1), order="xy")
    # (H, W, 2) with H == 2 is read as two rows (refused: a plan needs 3),
    # never as two planes of 2 x W... nor the other way round
    with pytest.raises(flowmotion.InvalidArgumentError, match="height must be at least 3"):
        flowmotion.estimate(np.zeros((2, 40, 2), np.float32), CAM)
    with pytest.raises(flowmotion.InvalidArgumentError, match="width must be at least 3"):
        flowmotion.estimate(np.zeros((2, 40, 2), np.float32), CAM, layout="2hw")
    with pytest.raises(ValueError, match="for layout '2hw', got \\(30, 40, 2\\)"):
        flowmotion.estimate(np.zeros((30, 40, 2), np.float32), CAM, layout="2hw")
    with pytest.raises(ValueError) as info:
        flowmotion.estimate_many(np.zeros((3, 30, 40, 2), np.float32), CAM, layout="n2hw")
    assert info.value.index == 0 and info.value.completed == []


def test_scikit_image_returns_v_then_u():
    """scikit-image's optical_flow_tvl1 returns (v, u) planes ("the
    estimated optical flow components for each axis", rows first): for a
    texture moved right by 1.5 px and up by 0.5 px, layout="2hw",
    order="vu" reads u = +1.5, v = -0.5 in the library's convention."""
    skr = pytest.importorskip("skimage.registration")
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)

    def texture(dx, dy):
        x, y = cols - dx, rows - dy
        return (np.sin(0.35 * x + 0.2 * y) + np.cos(0.25 * y - 0.15 * x)
                + 0.5 * np.sin(0.11 * x * 1.3 + 0.41 * y))

    sk = skr.optical_flow_tvl1(texture(0, 0), texture(1.5, -0.5))
    assert sk.shape == (2, H, W)
    with flowmotion.Context() as ctx, ctx.plan(W, H, CAM) as plan:
        ours = plan._flow(sk, planar=True, swap=True)   # what layout="2hw", order="vu" reads
        plan.estimate(sk, layout="2hw", order="vu")     # accepted as it is
    inner = ours[8:-8, 8:-8]
    assert abs(np.median(inner[..., 0]) - 1.5) < 0.05
    assert abs(np.median(inner[..., 1]) + 0.5) < 0.05
