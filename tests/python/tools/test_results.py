"""scripts/results.py (behind scripts/results.sh) on a throw-away repository
layout: what `run` keeps, what `check` reports, and what both refuse."""

import gzip
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[3] / "scripts" / "results.py"

EXPERIMENT = """set -euo pipefail
mkdir -p "$WORK/seed-0/test" "$WORK/dataset/meta" "$WORK/seed-0/child/meta"
echo '{"success": 0.5}' >"$WORK/seed-0/test/eval.json"
printf 'epoch,meta_loss,seconds_per_meta_step\\n1,0.25,%s\\n' "${SECONDS_PER_STEP:-0.1}" >"$WORK/seed-0/metrics.csv"
echo '| a | b |' >"$WORK/aggregate.md"
# Datasets (a folder with meta/info.json) hold no results, at any depth.
echo '{}' >"$WORK/dataset/meta/info.json"; echo '{}' >"$WORK/dataset/eval.json"
echo '{}' >"$WORK/seed-0/child/meta/info.json"; echo '{}' >"$WORK/seed-0/child/aggregate.json"
[ -z "${EXTRA:-}" ] || { mkdir -p "$WORK/extra"; echo x >"$WORK/extra/aggregate.json"; }
[ -z "${LOSS:-}" ] || printf 'epoch,meta_loss,seconds_per_meta_step\\n1,%s,0.1\\n' "$LOSS" >"$WORK/seed-0/metrics.csv"
exit "${FAIL:-0}"
"""


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    (tmp_path / "docs/results/demo").mkdir(parents=True)
    (tmp_path / "docs/results/demo/experiment.sh").write_text(EXPERIMENT)
    return tmp_path


def results(repo: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    environ = dict(os.environ, BIN=str(repo / "bin"), **env)
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=repo, env=environ, capture_output=True, text=True)


def test_run_keeps_the_results_and_check_reproduces_them(repo: Path) -> None:
    done = results(repo, "run", "demo")
    assert done.returncode == 0, done.stderr
    kept = sorted(p.relative_to(repo / "docs/results/demo").as_posix() for p in (repo / "docs/results/demo").rglob("*") if p.is_file())
    assert kept == ["aggregate.md", "experiment.sh", "seed-0/metrics.csv", "seed-0/test/eval.json.gz"]
    assert gzip.decompress((repo / "docs/results/demo/seed-0/test/eval.json.gz").read_bytes()) == b'{"success": 0.5}\n'
    # The wall-clock column is not a result: another time still reproduces.
    same = results(repo, "check", "demo", "runs/again", SECONDS_PER_STEP="9.9")
    assert same.returncode == 0, same.stdout + same.stderr
    assert "every committed result reproduced (3 files)" in same.stdout


def test_check_names_every_difference(repo: Path) -> None:
    assert results(repo, "run", "demo").returncode == 0
    other = results(repo, "check", "demo", "runs/loss", LOSS="0.5")
    assert other.returncode == 1 and "differs: seed-0/metrics.csv" in other.stdout, other.stdout
    extra = results(repo, "check", "demo", "runs/extra", EXTRA="1")
    assert extra.returncode == 1 and "not committed: extra/aggregate.json" in extra.stdout, extra.stdout
    (repo / "docs/results/demo/seed-0/test/eval.json.gz").write_bytes(b"not gzip")
    broken = results(repo, "check", "demo", "runs/broken")
    assert broken.returncode == 1 and "unreadable" in broken.stdout and "seed-0/test/eval.json" in broken.stdout


def test_refusals(repo: Path) -> None:
    for name in ["../demo", "a/b", ".hidden", "demo\n"]:
        r = results(repo, "check", name)
        assert r.returncode == 2 and "not an experiment name" in r.stderr, (name, r.stderr)
    assert "no committed results" in results(repo, "check", "demo").stderr
    failed = results(repo, "run", "demo", FAIL="1")
    assert failed.returncode == 3 and "failed (exit 1)" in failed.stderr
    assert results(repo, "run", "demo").returncode == 0
    (repo / "runs/taken").mkdir(parents=True)
    assert "exists" in results(repo, "check", "demo", "runs/taken").stderr
    inside = results(repo, "check", "demo", "docs/results/demo/work")
    assert inside.returncode == 2 and "inside docs/results" in inside.stderr
