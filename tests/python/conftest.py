"""Shared setup of the Python reader tests: LeRobot stays offline with a private
HF_HOME, and session fixtures for the dataset under test (BRICKLAY_DATASET,
default datasets/sample under the repository root)."""

import atexit
import json
import os
import shutil
import tempfile
from pathlib import Path

# LeRobot must never go to the Hub: everything is local.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
# `datasets` copies the parquet data into an arrow cache under HF_HOME; keep
# that (and any Hub token lookup) away from the user's real HF_HOME.
if "HF_HOME" not in os.environ:
    _hf_home = tempfile.mkdtemp(prefix="bricklay-hf-")
    os.environ["HF_HOME"] = _hf_home
    atexit.register(shutil.rmtree, _hf_home, ignore_errors=True)

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


def _dataset_dir() -> Path:
    d = Path(os.environ.get("BRICKLAY_DATASET", "datasets/sample"))
    if not d.is_absolute():
        d = (Path.cwd() / d) if (Path.cwd() / d).exists() else (REPO_ROOT / d)
    return d


@pytest.fixture(scope="session")
def root() -> Path:
    d = _dataset_dir()
    if not (d / "meta" / "info.json").is_file():
        pytest.fail(f"no dataset at {d} (set BRICKLAY_DATASET; meta/info.json missing)")
    return d


@pytest.fixture(scope="session")
def info(root) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())


@pytest.fixture(scope="session")
def data_files(root) -> list[Path]:
    files = sorted((root / "data").glob("*/*.parquet"))
    assert files, "no data/*/*.parquet files"
    return files


@pytest.fixture(scope="session")
def episodes_files(root) -> list[Path]:
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    assert files, "no meta/episodes/*/*.parquet files"
    return files


@pytest.fixture(scope="session")
def episodes(episodes_files):
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa.concat_tables([pq.read_table(f) for f in episodes_files]).to_pylist()


@pytest.fixture(scope="session")
def tasks_df(root):
    import pandas as pd

    return pd.read_parquet(root / "meta" / "tasks.parquet")


@pytest.fixture(scope="session")
def lerobot_ds(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("bricklay/local", root=root)


@pytest.fixture(scope="session")
def probe(episodes) -> list[int]:
    """First, second and last frame of each episode (crosses every boundary)."""
    out = []
    for ep in episodes:
        lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
        out += [lo, min(lo + 1, hi - 1), hi - 1]
    return sorted(set(out))
