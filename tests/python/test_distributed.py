"""flowmotion.distributed on a LocalCluster of two worker processes: results
equal the single-process ones field for field, in input order, for dask
arrays, bags and frame pairs; every worker creates one context and one plan
per parameter set however many tasks it runs; failures name the field or are
recorded. Skipped when dask, distributed or pandas are not installed."""
import json
import os
import pickle

import numpy as np
import pytest

pytest.importorskip("dask")
pytest.importorskip("dask.array")
pytest.importorskip("dask.bag")
distributed = pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")

import dask.array as da  # noqa: E402
import dask.bag as db  # noqa: E402

import flowmotion  # noqa: E402
import flowmotion.distributed as fmd  # noqa: E402
import reference as ref  # noqa: E402
from conftest import CAMERAS  # noqa: E402

W, H, CAM = CAMERAS[0]
N = 14
# most tests here are about the plumbing and use the one-pass method; the
# default (auto, as everywhere) has its own test
M0 = "bh-translation"


def fields(n, seed=3):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        T = ref.unit((0.3 * np.sin(i), 0.2 * np.cos(1.7 * i), 1.0))
        omega = (0.002 * np.cos(i), -0.001 * i / n, 0.001)
        f = ref.motion_field(W, H, CAM, T, omega, ref.random_depth(rng, W, H))
        out.append(f + rng.normal(0, 0.02, f.shape))
    return np.stack(out).astype(np.float32)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=40)
    c = distributed.Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def single_process(ctx, block, method, masks=None, **options):
    with ctx.plan(W, H, CAM, **options) as plan:
        return [plan.estimate(f, method=method, mask=None if masks is None else masks[i])
                for i, f in enumerate(block)]


def test_the_default_method_is_auto_as_everywhere(client):
    """fmd.estimate, Plan.estimate_many and flowmotion.estimate_many default
    to method auto, as flowmotion.estimate and Plan.estimate do."""
    flows = fields(3)
    with flowmotion.Context() as ctx:
        want = single_process(ctx, flows, "auto")
        with ctx.plan(W, H, CAM) as plan:
            many = plan.estimate_many(flows)
    assert [m.method for m in many] == ["auto"] * 3
    np.testing.assert_array_equal([m.T for m in many], [m.T for m in want])
    np.testing.assert_array_equal([m.T for m in flowmotion.estimate_many(flows, CAM)],
                                  [m.T for m in want])
    df = fmd.estimate(flows, CAM, client=client)
    assert (df["method"] == "auto").all() and (df["model"] == "general").all()
    np.testing.assert_array_equal(df[["T_x", "T_y", "T_z"]].to_numpy(),
                                  np.array([m.T for m in want]))


def assert_same(df, motions, method):
    assert list(df.index) == list(range(len(motions)))
    assert df.index.name == "field"
    assert (df["method"] == method).all()
    assert df["error"].isna().all()
    np.testing.assert_array_equal(df[["T_x", "T_y", "T_z"]].to_numpy(),
                                  np.array([m.T for m in motions]))
    np.testing.assert_array_equal(df[["omega_x", "omega_y", "omega_z"]].to_numpy(),
                                  np.array([m.omega for m in motions]))
    assert df["n_valid"].tolist() == [m.n_valid for m in motions]
    np.testing.assert_array_equal(df["condition"].to_numpy(), [m.condition for m in motions])


@pytest.mark.parametrize("method", ["bh-translation", "subspace-whitened"])
def test_dask_array_equals_single_process(client, ctx, method):
    block = fields(N)
    flows = da.from_array(block, chunks=(4, H, W, 2))   # 4 tasks, the last one short
    df = fmd.estimate(flows, CAM, method=method, client=client)
    assert_same(df, single_process(ctx, block, method), method)


def test_numpy_input_masks_and_options(client, ctx):
    block = fields(N, seed=4)
    masks = np.ones((N, H, W), bool)
    masks[:, :10, :12] = False
    masks[5, 20:, :] = False
    df = fmd.estimate(block, CAM, method="subspace-biased", masks=masks, chunk=5, spacing=4,
                      client=client)
    assert_same(df, single_process(ctx, block, "subspace-biased", masks=masks, spacing=4),
                "subspace-biased")


def test_bag_in_input_order(client, ctx):
    block = fields(N, seed=5)
    bag = db.from_sequence(list(block), npartitions=3)
    df = fmd.estimate(bag, CAM, method="bh-general", client=client)
    assert_same(df, single_process(ctx, block, "bh-general"), "bh-general")


def test_one_context_and_plan_per_worker(client):
    block = fields(N, seed=6)
    client.run(lambda: fmd.worker_stats())   # every worker imports the module
    before = client.run(fmd.worker_stats)
    # two different arrays (7 tasks each on 2 workers): identical graphs could
    # be served from the scheduler's memory without running a task
    for seed in (6, 7):
        flows = da.from_array(fields(N, seed=seed), chunks=(2, H, W, 2))
        fmd.estimate(flows, CAM, method="bh-rotation", mask_size=5, client=client)
    after = client.run(fmd.worker_stats)
    assert len(after) == 2
    tasks = sum(after[a]["tasks"] - before[a]["tasks"] for a in after)
    assert tasks == 14
    assert sum(after[a]["fields"] - before[a]["fields"] for a in after) == 2 * N
    assert len({st["pid"] for st in after.values()}) == 2   # two processes
    key = (W, H, (CAM.fx, CAM.fy, CAM.cx, CAM.cy), (("mask_size", 5),))
    for a, st in after.items():
        assert st["contexts_created"] == 1
        # this parameter set's plan: created once on each worker that ran a task
        assert st["plans_created"] - before[a]["plans_created"] <= 1
        if st["tasks"] > before[a]["tasks"]:
            assert key in st["plans"]


def test_frame_pairs_through_horn_schunck(client, ctx):
    from flowmotion import flow as fmflow
    rng = np.random.default_rng(8)
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    pairs = []
    for i in range(4):
        f = lambda dx, dy: sum(np.sin(0.3 * (cols - dx) * np.cos(t) + 0.3 * (rows - dy) *
                                      np.sin(t) + p)
                               for t, p in zip(np.linspace(0, 3, 5) + i, rng.uniform(0, 6, 5)))
        pairs.append(np.stack([f(0, 0), f(0.8 + 0.2 * i, -0.5)]))
    pairs = np.stack(pairs).astype(np.float32)            # (4, 2, H, W)
    opts = {"levels": 2, "iterations": 10, "warps": 2}
    flows = np.stack([fmflow.horn_schunck(a, b, context=ctx, **opts) for a, b in pairs])
    want = single_process(ctx, flows, "bh-translation")
    df = fmd.estimate(da.from_array(pairs, chunks=(2, 2, H, W)), CAM, method=M0, pairs=True,
                      flow_options=opts, client=client)
    assert_same(df, want, "bh-translation")
    bag = db.from_sequence([(a, b) for a, b in pairs], npartitions=2)
    assert_same(fmd.estimate(bag, CAM, method=M0, pairs=True, flow_options=opts, client=client), want,
                "bh-translation")


def test_failures_name_the_field_or_are_recorded(client, ctx):
    block = fields(6, seed=9)
    block[4] = np.nan
    flows = da.from_array(block, chunks=(3, H, W, 2))
    with pytest.raises(flowmotion.NoValidPixelsError, match="field 4 of the input"):
        fmd.estimate(flows, CAM, method=M0, client=client)
    df = fmd.estimate(flows, CAM, method=M0, errors="record", client=client)
    assert df["error"].notna().tolist() == [False] * 4 + [True, False]
    assert "NoValidPixelsError" in df.loc[4, "error"]
    assert np.isnan(df.loc[4, "T_x"])
    good = single_process(ctx, block[[0, 1, 2, 3, 5]], "bh-translation")
    np.testing.assert_array_equal(df.loc[[0, 1, 2, 3, 5], ["T_x", "T_y", "T_z"]].to_numpy(),
                                  np.array([m.T for m in good]))


def test_bad_input():
    block = fields(2)
    with pytest.raises(ValueError, match=r"\(N, H, W, 2\)"):
        fmd.estimate(da.zeros((2, H, W, 3), chunks=1), CAM, method=M0)
    with pytest.raises(ValueError, match="method must be one of"):
        fmd.estimate(block, CAM, method="bh-nope")
    with pytest.raises(TypeError, match="Camera"):
        fmd.estimate(block, (1, 1, 1, 1))
    with pytest.raises(TypeError, match="unknown plan option"):
        fmd.estimate(block, CAM, method=M0, spacng=4)
    with pytest.raises(ValueError, match="errors must be"):
        fmd.estimate(block, CAM, method=M0, errors="ignore")
    with pytest.raises(ValueError, match="masks must be an array of shape"):
        fmd.estimate(block, CAM, method=M0, masks=np.ones((2, H, W + 1), bool))
    with pytest.raises(TypeError, match="dask array, a numpy array, a dask bag, or file paths"):
        fmd.estimate([block[0]], CAM, method=M0)
    with pytest.raises(ValueError, match="pairs=True"):
        fmd.estimate(block, CAM, method=M0, pairs=True)


def test_bag_item_of_another_shape(client):
    items = list(fields(3)) + [np.zeros((H, W + 2, 2), np.float32)]
    with pytest.raises(ValueError, match=r"item 1 of bag partition 1 has shape"):
        fmd.estimate(db.from_sequence(items, npartitions=2), CAM, method=M0, client=client)


# ---- file inputs: every worker reads its own files -------------------------------
def write_fields(folder, block, kinds=(".flo",)):
    """Write field i as flow_<i>.<kind> (kinds cycled); the paths, in order."""
    from flowmotion import io as fio
    paths = []
    for i, f in enumerate(block):
        kind = kinds[i % len(kinds)]
        p = folder / f"flow_{i}{kind}"
        if kind == ".npy":
            np.save(p, f.astype(np.float64))           # converted on reading
        elif kind == ".npz":
            np.savez_compressed(p, flow=f)
        else:
            fio.write_flow(p, f)
        paths.append(str(p))
    return paths


def test_flow_files_equal_single_process(client, ctx, tmp_path):
    from flowmotion import io as fio
    block = fields(N, seed=10)
    paths = write_fields(tmp_path, block, kinds=(".flo", ".npy", ".png", ".npz"))
    # what the worker reads: KITTI PNG quantises to 1/64 px
    read = np.stack([fio.read_kitti_flow(p) if p.endswith(".png") else block[i]
                     for i, p in enumerate(paths)])
    for method in ("bh-translation", "subspace-whitened"):
        want = single_process(ctx, read, method)
        df = fmd.estimate(paths, CAM, method=method, chunk=4, client=client)
        assert_same(df, want, method)
        assert df["path"].tolist() == paths
    # a folder (natural order: flow_10 after flow_9) and a glob pattern
    df = fmd.estimate(tmp_path, CAM, method=M0, chunk=5, client=client)
    assert df["path"].tolist() == paths
    assert_same(df, single_process(ctx, read, "bh-translation"), "bh-translation")
    df = fmd.estimate(str(tmp_path / "flow_1*"), CAM, method=M0, client=client)
    assert df["path"].tolist() == [paths[1]] + paths[10:]


def test_flow_files_with_one_mask_and_robust(client, ctx, tmp_path):
    block = fields(6, seed=11)
    block[:, 5:15, 20:40] += (2.5, -1.5)     # a moving object
    paths = write_fields(tmp_path, block)
    mask = np.ones((H, W), bool)
    mask[:, :6] = False
    from flowmotion import io as fio
    fio.write_image(tmp_path / "mask.png", mask.astype(np.uint8) * 255)
    with ctx.plan(W, H, CAM) as plan:
        want = [plan.estimate(f, method="bh-general", robust="tukey", mask=mask) for f in block]
    for m in (mask, tmp_path / "mask.png"):
        df = fmd.estimate(paths, CAM, method="bh-general", robust="tukey", mask=m, chunk=4,
                          client=client)
        assert_same(df, want, "bh-general")
        assert df["inliers"].tolist() == [int((w.weights >= 0.5).sum()) for w in want]
    df = fmd.estimate(paths, CAM, method="bh-general", client=client)
    assert (df["inliers"] == -1).all()


def test_missing_and_corrupt_files_are_recorded_per_item(client, ctx, tmp_path):
    block = fields(7, seed=12)
    paths = write_fields(tmp_path, block)
    os.remove(paths[2])                                         # missing
    with open(paths[4], "r+b") as f:                            # truncated
        f.truncate(100)
    (tmp_path / "flow_5.flo").write_bytes(b"not a flow file at all")
    small = tmp_path / "small.flo"                              # another size
    from flowmotion import io as fio
    fio.write_flo(small, np.zeros((H - 1, W, 2), np.float32))
    paths.append(str(small))
    good = [0, 1, 3, 6]
    df = fmd.estimate(paths, CAM, method=M0, errors="record", chunk=3, client=client)
    assert list(df.index) == list(range(8))
    bad = df["error"].notna()
    assert bad.tolist() == [i not in good for i in range(8)]
    assert "FileNotFoundError" in df.loc[2, "error"]
    assert "FormatError" in df.loc[4, "error"] and "truncated" in df.loc[4, "error"]
    assert "FormatError" in df.loc[5, "error"] and "flow_5.flo" in df.loc[5, "error"]
    assert f"{W} x {H - 1} pixels" in df.loc[7, "error"]
    assert np.isnan(df.loc[[2, 4, 5, 7], "T_x"]).all()
    assert (df.loc[[2, 4, 5, 7], "n_valid"] == -1).all()
    want = single_process(ctx, block[good], "bh-translation")
    np.testing.assert_array_equal(df.loc[good, ["T_x", "T_y", "T_z"]].to_numpy(),
                                  np.array([m.T for m in want]))
    # errors="raise": the failure names field and file (of several failing
    # fields, the one whose task fails first)
    with pytest.raises(fmd.InputError) as info:
        fmd.estimate(paths[:4], CAM, method=M0, chunk=3, client=client)
    assert info.value.field == 2 and info.value.path == paths[2]
    assert str(info.value).startswith(f"field 2 of the input: cannot use {paths[2]}: "
                                      "FileNotFoundError")
    # the client reads the first file for the size: when it is the broken one
    with pytest.raises(fmd.InputError, match="field 0 of the input"):
        fmd.estimate([paths[2]] + paths, CAM, method=M0, client=client)
    df = fmd.estimate([paths[2]] + paths[:2], CAM, method=M0, errors="record", client=client)
    assert df["error"].notna().tolist() == [True, False, False]
    # nothing readable and no size=: every row says why
    df = fmd.estimate([paths[2], paths[5]], CAM, method=M0, errors="record", client=client)
    assert df["error"].notna().all()
    # a field that fails in the estimator is named with its file
    nan_path = tmp_path / "nan.flo"
    fio.write_flo(nan_path, np.full((H, W, 2), np.nan, np.float32))
    with pytest.raises(flowmotion.NoValidPixelsError, match=r"field 1 of the input \(.*nan.flo\)"):
        fmd.estimate([paths[0], str(nan_path)], CAM, method=M0, client=client)


def test_numpy_flow_files_checked_before_reading(tmp_path):
    """.npy / .npz flow (read here until flowmotion.io.read_flow reads them):
    Fortran order, big-endian and integer arrays are converted; a wrong shape,
    several arrays, a truncated file or a pickle are refused naming the file."""
    from flowmotion import io as fio
    rng = np.random.default_rng(14)
    a = rng.normal(size=(5, 7, 2))
    a[1, 2, 0] = np.nan
    a[3, 3, 1] = 2e9                       # unknown: both components NaN, as read_flo
    for name, arr in (("f.npy", np.asfortranarray(a)), ("b.npy", a.astype(">f4")),
                      ("c.npz", a.astype(np.float32))):
        (np.save if name.endswith(".npy") else np.savez)(tmp_path / name, arr)
        valid = fio.flow_valid(a)
        for got in (fmd._read_flow_file(tmp_path / name), fmd._load_numpy_flow(tmp_path / name)):
            assert got.dtype == np.float32 and got.shape == (5, 7, 2)
            assert np.isnan(got[~valid]).all()
            np.testing.assert_array_equal(got[valid], a.astype(np.float32)[valid])
    np.savez(tmp_path / "two.npz", a=a, b=a)
    np.save(tmp_path / "bad.npy", a[..., :1])
    np.save(tmp_path / "obj.npy", np.array([{"x": 1}], object), allow_pickle=True)
    (tmp_path / "trunc.npy").write_bytes((tmp_path / "f.npy").read_bytes()[:-10])
    for name, words in (("two.npz", "exactly one array"), ("bad.npy", "(H, W, 2) array"),
                        ("obj.npy", "(H, W, 2) array"), ("trunc.npy", "size mismatch")):
        with pytest.raises(fio.FormatError) as info:
            fmd._load_numpy_flow(tmp_path / name)   # this module's reader, whatever io has
        assert name in str(info.value) and words in str(info.value)


def test_input_error_pickles():
    exc = fmd.InputError("field 3 of the input: cannot use a.flo: OSError: x", 3, "a.flo")
    back = pickle.loads(pickle.dumps(exc))
    assert (str(back), back.field, back.path) == (str(exc), 3, "a.flo")


def test_frame_files_through_horn_schunck(client, ctx, tmp_path):
    from flowmotion import flow as fmflow
    from flowmotion import io as fio
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    frames = []
    for i in range(6):
        img = 128 + 60 * np.sin(0.3 * (cols - 0.9 * i)) * np.cos(0.25 * (rows + 0.4 * i))
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    names = []
    for i, img in enumerate(frames):
        p = tmp_path / f"frame_{i}.png"
        fio.write_image(p, img)
        names.append(str(p))
    opts = {"levels": 2, "iterations": 10, "warps": 2}
    grey = [fio.read_gray(p) for p in names]
    flows = np.stack([fmflow.horn_schunck(a, b, context=ctx, **opts)
                      for a, b in zip(grey[:-1], grey[1:])])
    want = single_process(ctx, flows, "bh-translation")
    for data in (tmp_path, names, str(tmp_path / "frame_*.png")):
        df = fmd.estimate(data, CAM, method=M0, pairs=True, flow_options=opts, chunk=2, client=client)
        assert_same(df, want, "bh-translation")
        assert df["frame0"].tolist() == names[:-1] and df["frame1"].tolist() == names[1:]
    explicit = [(names[0], names[2]), (names[3], names[1])]
    flows2 = np.stack([fmflow.horn_schunck(grey[0], grey[2], context=ctx, **opts),
                       fmflow.horn_schunck(grey[3], grey[1], context=ctx, **opts)])
    df = fmd.estimate(explicit, CAM, method=M0, pairs=True, flow_options=opts, client=client)
    assert_same(df, single_process(ctx, flows2, "bh-translation"), "bh-translation")
    # a corrupt frame spoils the two pairs that use it, recorded
    (tmp_path / "frame_3.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    df = fmd.estimate(names, CAM, method=M0, pairs=True, flow_options=opts, errors="record", chunk=2,
                      client=client)
    assert df["error"].notna().tolist() == [False, False, True, True, False]
    assert "frame_3.png" in df.loc[2, "error"] and "frame_3.png" in df.loc[3, "error"]
    np.testing.assert_array_equal(df.loc[[0, 1, 4], ["T_x", "T_y", "T_z"]].to_numpy(),
                                  np.array([want[i].T for i in (0, 1, 4)]))


def test_path_input_arguments(tmp_path):
    block = fields(2)
    paths = write_fields(tmp_path, block)
    cases = [
        (dict(data=paths, masks=np.ones((2, H, W), bool)), ValueError, "files take mask="),
        (dict(data=paths, mask=np.ones((H, W + 1), bool)), ValueError,
         f"mask must have the fields' shape ({H}, {W})"),
        (dict(data=paths, layout="n2hw"), ValueError, "layout and order apply to arrays"),
        (dict(data=paths, size=(W,)), ValueError, "size must be (width, height)"),
        (dict(data=block, size=(W, H)), ValueError, "size= is for file inputs"),
        (dict(data=str(tmp_path / "nothing*"), ), ValueError, "matches no file"),
        (dict(data=tmp_path / "gone.flo"), fmd.InputError, "gone.flo: FileNotFoundError"),
        (dict(data=paths, spacing="8"), TypeError, "option spacing must be an integer"),
        (dict(data=paths, robust="huber", method="auto"), ValueError,
         "robust by construction"),
        (dict(data=[paths[0]], pairs=True), ValueError, "needs at least 2 images"),
        (dict(data=[(paths[0],)], pairs=True), ValueError, "(frame0, frame1) paths"),
    ]
    (tmp_path / "clip.mp4").write_bytes(b"")
    os.mkdir(tmp_path / "nothing_here")
    cases.append((dict(data=tmp_path / "nothing_here"), ValueError, "no flow files"))
    for kw, exc, words in cases:
        data = kw.pop("data")
        with pytest.raises(exc) as info:
            fmd.estimate(data, CAM, **kw)
        assert words in str(info.value), (kw, str(info.value))
    assert len(fmd.estimate([], CAM, method=M0)) == 0
    # an empty video: without flowmotion.frames (the video reader) the
    # message says what to install, with it the header cannot be read
    try:
        import flowmotion.frames  # noqa: F401
        import av  # noqa: F401
        want = (fmd.InputError, "clip.mp4: cannot read the video's header")
    except ImportError:  # PyAV (the `video` extra) is not installed
        want = (ImportError, "video")
    with pytest.raises(want[0]) as info:
        fmd.estimate(tmp_path / "clip.mp4", CAM, method=M0, pairs=True)
    assert want[1] in str(info.value)


def test_array_layouts_and_one_mask(client, ctx):
    block = fields(N, seed=13)
    mask = np.ones((H, W), bool)
    mask[:8] = False
    planes = np.ascontiguousarray(np.moveaxis(block, -1, 1)[:, ::-1])    # (N, 2, H, W) v, u
    with ctx.plan(W, H, CAM) as plan:
        want = [plan.estimate(f, method="bh-general", mask=mask) for f in block]
    df = fmd.estimate(da.from_array(planes, chunks=(5, 2, H, W)), CAM, method="bh-general",
                      layout="n2hw", order="vu", mask=mask, client=client)
    assert_same(df, want, "bh-general")
    bag = db.from_sequence(list(planes), npartitions=3)
    df = fmd.estimate(bag, CAM, method="bh-general", layout="2hw", order="vu", mask=mask,
                      client=client)
    assert_same(df, want, "bh-general")
    with pytest.raises(ValueError, match="take layout='n2hw'"):
        fmd.estimate(planes, CAM, method=M0)


def test_scaling_bench_runs(tmp_path):
    """bench/dask_scaling.py end to end on a tiny input: every case gives
    the in-process T (no timing is asserted)."""
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).resolve().parents[2] / "bench" / "dask_scaling.py"
    spec = importlib.util.spec_from_file_location("dask_scaling", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--n", "6", "--width", "32", "--height", "24", "--runs", "1", "--workers",
                "1", "--chunk", "4", "--out", str(tmp_path)])
    result = json.loads((tmp_path / "distributed.json").read_text())
    assert set(result["cases"]) == {"inproc_files", "inproc_memory", "paths_1", "arrays_1"}
    assert result["cases"]["paths_1"]["same_as_inproc"]
    assert result["cases"]["arrays_1"]["same_as_inproc"]
    assert "| paths_1 | 1 |" in (tmp_path / "distributed.md").read_text()


def test_videos_decoded_on_the_workers(client, ctx, tmp_path):
    """pairs=True with videos: one task per video decodes it on its worker;
    the rows equal the single-process Horn-Schunck + estimate of the same
    decoded frames, with video, frame indices and times; a corrupt video is
    recorded in its own row. (Needs flowmotion.frames and PyAV: after
    issue 13's video reader.)"""
    frames = pytest.importorskip("flowmotion.frames")
    av = pytest.importorskip("av")
    vm = pytest.importorskip("videomaker")
    if "ffv1" not in av.codecs_available:
        pytest.skip("FFmpeg without ffv1")
    from flowmotion import flow as fmflow
    w, h = vm.W, vm.H
    cam = flowmotion.Camera(vm.F, vm.F, vm.CX, vm.CY)
    clips = []
    for k, n in enumerate((12, 5)):
        p = tmp_path / f"clip{k}.mkv"
        vm.encode(p, vm.frames_u8(n), "ffv1", "gray", rate=25)     # lossless
        clips.append(str(p))
    opts = {"levels": 3, "iterations": 20, "warps": 2}
    want, where = [], []
    for p in clips:
        fr = list(frames.video_frames(p))
        for a, b in zip(fr[:-1], fr[1:]):
            f = fmflow.horn_schunck(a.image, b.image, context=ctx, **opts)
            with ctx.plan(w, h, cam) as plan:
                want.append(plan.estimate(f, method="bh-translation"))
            where.append((p, a.index, b.index, a.time, b.time))
    df = fmd.estimate(clips, cam, method=M0, pairs=True, flow_options=opts, chunk=4, client=client)
    assert len(df) == 11 + 4
    np.testing.assert_array_equal(df[["T_x", "T_y", "T_z"]].to_numpy(),
                                  np.array([m.T for m in want]))
    assert list(zip(df["video"], df["frame0"], df["frame1"], df["time0"], df["time1"])) == where
    assert list(df.index) == list(range(15)) and df["error"].isna().all()
    # the focus of expansion of the rendered camera: T towards (FOE - c) / f
    foe = np.array([vm.FOE[0] - vm.CX, vm.FOE[1] - vm.CY]) / vm.F
    T = df[["T_x", "T_y", "T_z"]].to_numpy()
    assert np.allclose(T[:, :2] / T[:, 2:], foe, atol=0.05)
    # a corrupt video: its own row, the others estimated
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 200)
    df = fmd.estimate([clips[1], str(bad)], cam, pairs=True, flow_options=opts,
                      errors="record", size=(w, h), client=client)
    assert df["error"].notna().tolist() == [False] * 4 + [True]
    assert df.loc[4, "video"] == str(bad) and "FormatError" in df.loc[4, "error"]
    with pytest.raises(fmd.InputError, match="broken.mp4"):
        fmd.estimate([str(bad)], cam, pairs=True, client=client)
