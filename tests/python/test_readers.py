"""Third-party readers open a bricklay dataset (LeRobot v3.0 layout).

Run with the venv from scripts/python-env.sh:

    PY=$(scripts/python-env.sh | tail -1)
    BRICKLAY_DATASET=path/to/dataset "$PY" -m pytest -q tests/python

BRICKLAY_DATASET defaults to datasets/sample under the repository root.
"""

import pytest

VECTOR_DTYPES = {"float32", "float64", "int64", "int32", "bool"}


def _frame_features(info):
    return {k: ft for k, ft in info["features"].items() if ft["dtype"] not in ("video", "image")}


def _visual_features(info):
    return {k: ft for k, ft in info["features"].items() if ft["dtype"] in ("video", "image")}


# --------------------------------------------------------------------- pyarrow


def test_pyarrow_reads_every_parquet_file(root):
    import pyarrow.parquet as pq

    files = sorted(root.rglob("*.parquet"))
    assert files
    for f in files:
        t = pq.read_table(f)
        assert t.num_rows > 0, f"{f.relative_to(root)} is empty"


def test_pyarrow_data_types_match_info(info, data_files):
    import pyarrow as pa
    import pyarrow.parquet as pq

    feats = _frame_features(info)
    for f in data_files:
        schema = pq.read_schema(f)
        for key, ft in feats.items():
            assert key in schema.names, f"{f.name}: column {key} missing"
            typ = schema.field(key).type
            shape = list(ft["shape"])
            want = pa.from_numpy_dtype(ft["dtype"]) if ft["dtype"] in VECTOR_DTYPES else None
            if shape == [1]:
                # LeRobot types shape-[1] features as plain values, not lists
                assert not pa.types.is_list(typ) and not pa.types.is_fixed_size_list(typ), (key, typ)
                if want is not None:
                    assert typ == want, (key, typ, ft["dtype"])
            elif len(shape) == 1:
                assert pa.types.is_fixed_size_list(typ), (key, typ)
                assert typ.list_size == shape[0], (key, typ, shape)
                if want is not None:
                    assert typ.value_type == want, (key, typ, ft["dtype"])


def test_pyarrow_totals_and_index_columns(info, data_files, episodes):
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pa.concat_tables([pq.read_table(f, columns=["index", "episode_index", "frame_index", "timestamp"]) for f in data_files])
    assert t.num_rows == info["total_frames"]
    assert len(episodes) == info["total_episodes"]
    idx = t.column("index").to_numpy()
    np.testing.assert_array_equal(idx, np.arange(len(idx)))
    ts = t.column("timestamp").to_numpy()
    fi = t.column("frame_index").to_numpy()
    np.testing.assert_allclose(ts, fi / info["fps"], atol=1e-6)
    for i, ep in enumerate(episodes):
        assert ep["episode_index"] == i
        lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
        assert hi - lo == ep["length"]
        assert set(t.column("episode_index").to_numpy()[lo:hi]) == {i}


# ---------------------------------------------------------------------- polars


def test_polars_reads_and_groups(root, info, data_files, episodes_files):
    import polars as pl

    data = pl.concat([pl.read_parquet(f) for f in data_files])
    eps = pl.concat([pl.read_parquet(f) for f in episodes_files])
    tasks = pl.read_parquet(root / "meta" / "tasks.parquet")
    assert data.height == info["total_frames"]
    assert eps.height == info["total_episodes"]
    assert tasks.height == info["total_tasks"]
    assert {"task", "task_index"} <= set(tasks.columns)

    per_ep = data.group_by("episode_index").agg(pl.len().alias("n"), pl.col("frame_index").max().alias("last"))
    joined = per_ep.join(eps.select("episode_index", "length"), on="episode_index").sort("episode_index")
    assert joined.height == info["total_episodes"]
    assert (joined["n"] == joined["length"]).all()
    assert (joined["last"] == joined["length"] - 1).all()

    per_task = data.group_by("task_index").agg(pl.len().alias("n")).join(tasks, on="task_index", how="left")
    assert per_task["task"].null_count() == 0
    assert per_task["n"].sum() == info["total_frames"]


# -------------------------------------------------------------------- LeRobot


def test_lerobot_metadata(lerobot_ds, info):
    assert lerobot_ds.meta.info.codebase_version == info["codebase_version"] == "v3.0"
    assert len(lerobot_ds) == info["total_frames"]
    assert lerobot_ds.num_episodes == info["total_episodes"]
    assert lerobot_ds.fps == info["fps"]
    assert len(lerobot_ds.meta.tasks) == info["total_tasks"]


def test_lerobot_frames_cross_episode_boundaries(lerobot_ds, episodes, probe):
    for i in probe:
        item = lerobot_ds[i]
        ep_idx = item["episode_index"].item()
        ep = episodes[ep_idx]
        assert ep["dataset_from_index"] <= i < ep["dataset_to_index"], (i, ep_idx)
        assert item["index"].item() == i
        assert item["frame_index"].item() == i - ep["dataset_from_index"]


def test_lerobot_task_strings(lerobot_ds, episodes, tasks_df, probe):
    # tasks.parquet: task strings are the pandas index, looked up by task_index
    by_index = {int(row.task_index): str(name) for name, row in tasks_df.iterrows()}
    for i in probe:
        item = lerobot_ds[i]
        task = item["task"]
        assert isinstance(task, str), f"task is {task!r}: tasks.parquet lacks its pandas index metadata?"
        assert task == by_index[item["task_index"].item()]
        ep = episodes[item["episode_index"].item()]
        if "tasks" in ep:
            assert task in ep["tasks"]


def test_lerobot_decoded_visual_shapes(lerobot_ds, info, probe):
    visual = _visual_features(info)
    if not visual:
        pytest.skip("dataset has no image/video features")
    for i in probe[:6]:
        item = lerobot_ds[i]
        for key, ft in visual.items():
            h, w, c = ft["shape"]  # info.json is (height, width, channels)
            x = item[key]
            assert x.ndim == 3, (key, tuple(x.shape))
            if ft.get("info", {}).get("is_depth_map") and ft["dtype"] == "image":
                assert tuple(x.shape) == (1, h, w), (key, tuple(x.shape))
            else:
                assert tuple(x.shape) == (c, h, w), (key, tuple(x.shape))  # decoded as (C, H, W)
                assert x.dtype.is_floating_point and 0.0 <= float(x.min()) and float(x.max()) <= 1.0


def test_lerobot_vector_shapes(lerobot_ds, info):
    item = lerobot_ds[0]
    for key, ft in _frame_features(info).items():
        shape = tuple(ft["shape"])
        got = tuple(item[key].shape)
        assert got == (() if shape == (1,) else shape), (key, got, shape)


def test_lerobot_delta_timestamps(root, info, episodes):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dt = 1.0 / info["fps"]
    state = "observation.state"
    assert state in info["features"]
    deltas = {state: [-dt, 0.0]}
    videos = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    for k in videos[:1]:
        deltas[k] = [-dt, 0.0]
    ds = LeRobotDataset("bricklay/local", root=root, delta_timestamps=deltas)
    plain = LeRobotDataset("bricklay/local", root=root)

    for ep in episodes[:3]:
        lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
        first, second = ds[lo], ds[lo + 1] if hi - lo > 1 else None
        # at episode start the previous frame is padded (clamped to the first)
        assert first[f"{state}_is_pad"].tolist() == [True, False]
        assert tuple(first[state].shape) == (2, *info["features"][state]["shape"])
        assert (first[state][0] == first[state][1]).all()
        for k in videos[:1]:
            assert first[f"{k}_is_pad"].tolist() == [True, False]
            h, w, c = info["features"][k]["shape"]
            assert tuple(first[k].shape) == (2, c, h, w)
        if second is not None:
            assert second[f"{state}_is_pad"].tolist() == [False, False]
            assert (second[state][0] == plain[lo][state]).all()
            assert (second[state][1] == plain[lo + 1][state]).all()
            for k in videos[:1]:
                assert second[f"{k}_is_pad"].tolist() == [False, False]
                assert (second[k][1] == plain[lo + 1][k]).all()
                assert (second[k][0] == plain[lo][k]).all()
