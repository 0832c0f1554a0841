"""The one-pass sums against float64 numpy, including at 1920 x 1080 where
the rounding must not grow with the image."""
import numpy as np
import pytest

import flowmotion
import reference as ref


def reference_sums(flow, cam, mask=None):
    x, y, u, v = ref.normalised(flow, cam, mask)
    q3 = u * y - v * x
    mono = [x ** (d - j) * y ** j for d in range(5) for j in range(d + 1)]
    G_terms = [v * v, u * u, q3 * q3, -u * v, -u * q3, v * q3]
    terms = {
        "G": G_terms,
        "geom": mono,
        "flow_u": [u * m for m in mono[:10]],
        "flow_v": [v * m for m in mono[:10]],
    }
    return {k: (np.array([t.sum() for t in ts]), np.array([np.abs(t).sum() for t in ts]))
            for k, ts in terms.items()}, x.size


@pytest.mark.parametrize("shape", [(48, 64), (1080, 1920)])
def test_moments_match_float64(ctx, rng, shape):
    h, w = shape
    cam = flowmotion.Camera(0.7 * w, 0.72 * w, 0.49 * w, 0.52 * h)
    T = ref.unit((0.2, 0.1, 1.0))
    flow = ref.motion_field(w, h, cam, T, (0.001, -0.002, 0.003),
                            ref.random_depth(rng, w, h, 2, 20)).astype(np.float32)
    with ctx.plan(w, h, cam) as plan:
        got = plan.moments(flow)
    want, n = reference_sums(flow, cam)
    assert got["n_valid"] == n
    worst = 0.0
    for key, (s, mag) in want.items():
        # each sum relative to the sum of |terms| (sums that cancel to ~0 have
        # no relative error of their own). The kernel adds float32 terms in
        # blocks of FM_BLOCK / 8 = 32 per SIMD lane, then in double: with the
        # rounding of each term (x^i y^j and the products, up to 5
        # roundings), the rounding error is ~sqrt(32 + 5) FLT_EPSILON ~ 7e-7
        # of sum |terms| in the mean square of one block, less over many blocks
        # (measured: 6e-8), and it does not depend on the CPU (the kernels give
        # identical bits on AVX2 and AVX-512)
        rel = np.abs(got[key] - s) / mag
        worst = max(worst, rel.max())
        assert np.all(rel < 1e-6), (key, rel)
    print(f"{w}x{h}: worst relative error {worst:.2e}")


def test_moments_with_mask_and_invalid(ctx, rng):
    h, w = 50, 70
    cam = flowmotion.Camera(60, 65, 30, 20)
    flow = rng.normal(0, 2, (h, w, 2)).astype(np.float32)
    flow[3, 4, 0] = np.nan
    flow[10, 11, 1] = np.inf
    flow[20, 5, 0] = 1e10
    mask = rng.random((h, w)) > 0.3
    with ctx.plan(w, h, cam) as plan:
        got = plan.moments(flow, mask=mask)
    want, n = reference_sums(flow, cam, mask)
    assert got["n_valid"] == n
    for key, (s, mag) in want.items():
        assert np.all(np.abs(got[key] - s) <= 1e-6 * mag), key
