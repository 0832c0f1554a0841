"""Motion.to_dict (issue 13, item 5): plain Python types that json.dumps
takes with allow_nan=False, one key per dataclass field (fields added later
appear without a change), flags by name, robust weights summarised unless
asked for."""
import dataclasses
import json
import math

import numpy as np
import pytest

import flowmotion
import reference as ref
from conftest import CAMERAS

W, H, CAM = CAMERAS[0]


def plain(value):
    """Only JSON's types, all the way down."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and plain(v) for k, v in value.items())
    if isinstance(value, list):
        return all(plain(v) for v in value)
    return value is None or type(value) in (bool, int, float, str)


def test_to_dict_of_an_estimate(ctx, rng):
    T = ref.unit((0.3, -0.2, 0.9))
    flow = ref.motion_field(W, H, CAM, T, (0.002, -0.001, 0.003), ref.random_depth(rng, W, H))
    flow = (flow + rng.normal(0, 0.01, flow.shape)).astype(np.float32)
    with ctx.plan(W, H, CAM) as plan:
        for method in ("bh-translation", "bh-general", "subspace-optimized"):
            m = plan.estimate(flow, method=method)
            d = m.to_dict()
            assert plain(d)
            assert json.loads(json.dumps(d, allow_nan=False)) == d
            names = [f.name for f in dataclasses.fields(m)]
            assert set(d) == set(names) | {"flag_bits"}
            assert d["T"] == m.T.tolist() and d["omega"] == m.omega.tolist()
            assert d["eigenvectors"] == m.eigenvectors.tolist()
            assert d["method"] == method and d["n_valid"] == m.n_valid == W * H
            assert d["flag_bits"] == m.flags
            for prop in ("has_translation", "has_rotation", "converged", "weak_translation",
                         "swapped", "sign_uncertain"):
                assert (prop in d["flags"]) == getattr(m, prop), (method, prop)
            assert d["weights"] is None
        r = plan.estimate(flow, method="bh-general", robust="tukey")
        d = r.to_dict()
        assert d["weights"] == {"shape": [H, W], "mean": pytest.approx(float(r.weights.mean())),
                                "inliers": int((r.weights >= 0.5).sum()),
                                "zero": int((r.weights == 0).sum())}
        assert len(json.dumps(d)) < 2000   # not the 3,072 weights
        full = r.to_dict(include_weights=True)
        assert np.array_equal(np.array(full["weights"], np.float32), r.weights)
        assert plain(full)
        with pytest.raises(TypeError, match="include_weights must be True or False"):
            r.to_dict(include_weights="yes")


def test_to_dict_non_finite_and_unknown_flags():
    m = flowmotion.Motion(T=np.array([0.0, 0.0, 1.0]), omega=np.array([np.nan, 0.0, 0.0]),
                          eigenvalues=np.array([0.0, 1.0, np.inf]), eigenvectors=np.eye(3),
                          condition=math.inf, residual=np.float32(np.nan), n_valid=np.int64(7),
                          method="bh-general", flags=0x01 | 0x04 | 0x10 | 0x400)
    d = m.to_dict()
    assert d["omega"] == [None, 0.0, 0.0] and d["eigenvalues"] == [0.0, 1.0, None]
    assert d["condition"] is None and d["residual"] is None
    assert d["n_valid"] == 7 and type(d["n_valid"]) is int
    assert d["flags"] == ["has_translation", "ambiguous", "converged", "0x400"]
    json.dumps(d, allow_nan=False)


def test_to_dict_includes_fields_added_later():
    """A field added to Motion (issue 11's covariance, say) appears by its
    name without a change to to_dict."""
    @dataclasses.dataclass(frozen=True, repr=False)
    class Later(flowmotion.Motion):
        covariance: "np.ndarray | None" = None
        model: str = "general"

    m = Later(T=np.zeros(3), omega=np.zeros(3), eigenvalues=np.zeros(3),
              eigenvectors=np.eye(3), condition=1.0, residual=0.0, n_valid=1, method="x",
              covariance=np.diag([1e-4, np.nan, 2e-4]))
    d = m.to_dict()
    assert d["covariance"] == [[1e-4, 0.0, 0.0], [0.0, None, 0.0], [0.0, 0.0, 2e-4]]
    assert d["model"] == "general"
    json.dumps(d, allow_nan=False)
