#!/usr/bin/env bash
# Run every test of bricklay: the Rust workspace (unit, integration and
# end-to-end tests), then the Python reader tests (pyarrow, polars and LeRobot's
# own LeRobotDataset) on the committed sample, on a multi-file dataset and on
# the sample's config generated with the lossless 16-bit depth images; the
# result checker of scripts/results.sh (tests/python/tools); the
# Gymnasium environment of python/ (tests/python/env, on the sample); then
# sharded generation through a real one-node Slurm (scripts/test-slurm.sh); and
# the main job's report.html in headless Chromium (scripts/test-report.sh). The
# tiny preset's dataset, checkpoint and evaluations against committed hashes
# (what a refactoring must not change) are the Rust end-to-end test's
# (tests/end_to_end.rs; scripts/check-golden.sh runs it alone).
# The Python environment is set up on first use and cached (scripts/python-env.sh).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

echo "== cargo test (release profile, the one profile for tests and runs)" >&2
. scripts/build.sh
cargo test --release --workspace

echo "== Python reader tests" >&2
PY=$(scripts/python-env.sh | tail -1)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# A second dataset whose episodes span several data files.
"$BIN/dataset-gen" synthetic --out "$work/multi" --tasks 5 --trials 3 --frames 20 \
    --data-file-bytes 20000 >&2
# The sample's config with --depth-png16 (20 episodes, about a second).
"$BIN/dataset-gen" generate --config datasets/sample.toml --depth-png16 --out "$work/png16" >&2
status=0
# pytest's options: tests/python/pyproject.toml.
readers=(tests/python --ignore=tests/python/env --ignore=tests/python/tools)
BRICKLAY_DATASET=datasets/sample "$PY" -m pytest "${readers[@]}" || status=$?
BRICKLAY_DATASET="$work/multi" "$PY" -m pytest "${readers[@]}" || status=$?
BRICKLAY_DATASET="$work/png16" "$PY" -m pytest "${readers[@]}" || status=$?

echo "== The result checker (scripts/results.py, tests/python/tools)" >&2
"$PY" -m pytest tests/python/tools || status=$?

echo "== The Gymnasium environment (python/: bricklay.BricklayEnv, LeRobot's train and eval)" >&2
BRICKLAY_DATASET=datasets/sample "$PY" -m pytest tests/python/env || status=$?

echo "== Sharded generation on a real Slurm (scripts/test-slurm.sh)" >&2
BRICKLAY_BIN=$BIN scripts/test-slurm.sh || status=$?

echo "== The main job's report.html in headless Chromium (scripts/test-report.sh)" >&2
scripts/test-report.sh || status=$?
exit $status
