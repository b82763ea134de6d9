#!/usr/bin/env bash
# The main job on the embedded default (the `tiny` preset): generate a dataset,
# validate it, and meta-train the policy on it for a few epochs.
# (Evaluation on the held-out walls joins this pipeline when it lands.)
#
#   scripts/pipeline.sh [WORK_DIR]      (default: runs/default)
#
# Writes WORK_DIR/dataset (LeRobot v3.0 layout), WORK_DIR/dataset.run.json (the
# generator's run report) and WORK_DIR/train (metrics.csv, loss.png, checkpoints).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-runs/default}
epochs=${BRICKLAY_EPOCHS:-3}
if [[ -e $work ]]; then
    echo "pipeline: $work exists; remove it or pass another folder" >&2
    exit 2
fi
mkdir -p "$work"
. scripts/build.sh
gen() { "$BIN/dataset-gen" "$@"; }
trainer() { "$BIN/trainer" "$@"; }

echo "== generate (preset tiny)" >&2
gen generate --preset tiny --out "$work/dataset"
echo "== validate" >&2
gen validate "$work/dataset"
echo "== train ($epochs epochs; BRICKLAY_EPOCHS changes it)" >&2
trainer inspect --dataset "$work/dataset"
trainer train --dataset "$work/dataset" --out "$work/train" --epochs "$epochs"
echo "pipeline: done — dataset card $work/dataset/README.md, losses $work/train/metrics.csv and $work/train/loss.png"
