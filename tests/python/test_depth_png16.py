"""The lossless depth images (`dataset-gen generate --depth-png16`), read by
third-party code: pyarrow + Pillow for the stored PNGs, numpy for the statistics,
and LeRobot's own LeRobotDataset. Skipped for datasets without the feature.

    BRICKLAY_DATASET=path/to/dataset "$PY" -m pytest -q tests/python
"""

import io
import json

import pytest

KEY = "observation.images.depth_mm"
GIF_KEY = "observation.images.depth"


@pytest.fixture(scope="session")
def feature(info):
    ft = info["features"].get(KEY)
    if ft is None:
        pytest.skip(f"dataset has no {KEY} (generated without --depth-png16)")
    return ft


@pytest.fixture(scope="session")
def camera(root):
    return json.loads((root / "meta" / "bricklay.json").read_text())["camera"]


@pytest.fixture(scope="session")
def depth_mm(feature, data_files):
    """Every frame's depth (uint16 mm), decoded by Pillow from pyarrow's bytes, in `index` order."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq
    from PIL import Image

    table = pa.concat_tables([pq.read_table(f, columns=["index", KEY]) for f in data_files])
    typ = table.schema.field(KEY).type
    assert typ == pa.struct([("bytes", pa.binary()), ("path", pa.string())]), typ
    frames = []
    for cell in table.column(KEY).to_pylist():
        img = Image.open(io.BytesIO(cell["bytes"]))
        assert img.format == "PNG" and img.mode == "I;16", (img.format, img.mode)
        frames.append(np.array(img, dtype=np.uint16))
    order = np.argsort(table.column("index").to_numpy())
    return np.stack(frames)[order]


def test_feature_is_declared_as_lerobot_expects(feature, camera):
    k = camera["intrinsics"]
    assert feature["dtype"] == "image"
    assert feature["shape"] == [k["height"], k["width"], 1]
    assert feature["names"] == ["height", "width", "channels"]
    assert feature["info"] == {"is_depth_map": True, "depth_unit": "mm"}


def test_every_png_is_16_bit_grey_of_the_camera_size(depth_mm, info, camera):
    k = camera["intrinsics"]
    assert depth_mm.shape == (info["total_frames"], k["height"], k["width"])
    # Depth in mm of a scene a few metres across; 0 only where nothing was hit.
    seen = depth_mm[depth_mm > 0]
    assert seen.size > 0.5 * depth_mm.size
    assert 100 < seen.min() and seen.max() < 20_000, (seen.min(), seen.max())


def test_stats_are_in_millimetres_and_match_numpy(root, depth_mm):
    import numpy as np

    stats = json.loads((root / "meta" / "stats.json").read_text())[KEY]
    values = depth_mm.astype(np.float64).ravel()
    want = {
        "min": values.min(),
        "max": values.max(),
        "mean": values.mean(),
        "std": values.std(),
        "q01": np.quantile(values, 0.01),
        "q10": np.quantile(values, 0.10),
        "q50": np.quantile(values, 0.50),
        "q90": np.quantile(values, 0.90),
        "q99": np.quantile(values, 0.99),
    }
    for name, v in want.items():
        got = np.asarray(stats[name])
        assert got.shape == (1, 1, 1), (name, got.shape)  # one channel, as LeRobot keeps images
        np.testing.assert_allclose(got.item(), v, rtol=1e-9, err_msg=name)
    assert stats["count"] == [values.size]


def test_png_depth_agrees_with_the_8_bit_gif(lerobot_ds, feature, depth_mm, probe, camera):
    """Both encodings of one render: quantising the PNG's millimetres as the GIF
    does gives the GIF's code, up to one step (the millimetre rounding)."""
    import numpy as np

    q = camera["depth_quantisation"]
    near, far = q["near_m"], q["far_m"]
    for i in probe[:6]:
        gif = np.rint(lerobot_ds[i][GIF_KEY][0].numpy() * 255).astype(int)
        z = depth_mm[i].astype(np.float64) / 1000.0
        inside = (depth_mm[i] > 0) & (z >= near + 0.001) & (z <= far - 0.001)
        code = 1 + np.rint((z - near) / (far - near) * 254)
        assert inside.mean() > 0.5
        assert np.abs(code[inside] - gif[inside]).max() <= 1
        # No depth in the PNG: no return in the GIF either.
        assert (gif[depth_mm[i] == 0] == 0).all()


def test_lerobot_returns_float_millimetres(lerobot_ds, feature, depth_mm, probe, camera):
    import torch

    k = camera["intrinsics"]
    assert KEY in lerobot_ds.meta.depth_keys and KEY in lerobot_ds.meta.image_keys
    for i in probe:
        x = lerobot_ds[i][KEY]
        assert x.dtype == torch.float32 and tuple(x.shape) == (1, k["height"], k["width"])
        assert torch.equal(x[0], torch.from_numpy(depth_mm[i].astype("float32")))
    # LeRobot's stats for the feature stay in mm (no rescaling from mm to mm).
    mean = lerobot_ds.meta.stats[KEY]["mean"]
    assert tuple(mean.shape) == (1, 1, 1) and float(mean.ravel()[0]) > 100


def test_lerobot_in_metres_and_with_delta_timestamps(root, info, feature, episodes, depth_mm):
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dt = 1.0 / info["fps"]
    ds = LeRobotDataset("bricklay/local", root=root, depth_output_unit="m", delta_timestamps={KEY: [-dt, 0.0]})
    ep = episodes[0]
    lo = ep["dataset_from_index"]
    item = ds[lo + 1]
    assert item[f"{KEY}_is_pad"].tolist() == [False, False]
    assert tuple(item[KEY].shape) == (2, 1, *depth_mm.shape[1:])
    want = torch.from_numpy(depth_mm[lo : lo + 2].astype("float32") / 1000.0)
    torch.testing.assert_close(item[KEY][:, 0], want)
    assert ds[lo][f"{KEY}_is_pad"].tolist() == [True, False]
