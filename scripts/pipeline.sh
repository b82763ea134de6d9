#!/usr/bin/env bash
# The whole pipeline on one preset (default: the embedded `tiny`):
# generate → validate → train (MAML, and the multi-task BC baseline) →
# evaluate on the held-out test walls open-loop and closed-loop → report.
#
#   scripts/pipeline.sh [WORK_DIR]      (default: runs/default)
#
# Settings (environment):
#   BRICKLAY_PRESET   generator preset (tiny | small | paper)       [tiny]
#   BRICKLAY_EPOCHS   training epochs (both runs)                    [3]
#   BRICKLAY_TRAIN_CONFIG  a trainer TOML config (both runs; the baseline
#                     gets mode = "multitask-bc" on top)             [defaults = Table 1]
#   BRICKLAY_SEED     generator, training and evaluation seed        [0]
#
# Writes into WORK_DIR: dataset/ (LeRobot v3.0 layout), dataset.run.json (the
# generator's run report), train/ (the MAML run: metrics.csv, loss.png,
# checkpoints, eval.json, eval.md, plots), train/closed-loop/ (the closed-loop
# evaluation), baseline/ (the BC run), and report.md (every step's wall time,
# the dataset summary and both evaluations).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-runs/default}
preset=${BRICKLAY_PRESET:-tiny}
epochs=${BRICKLAY_EPOCHS:-3}
seed=${BRICKLAY_SEED:-0}
if [[ -e $work ]]; then
    echo "pipeline: $work exists; remove it or pass another folder" >&2
    exit 2
fi
mkdir -p "$work"
. scripts/build.sh
gen() { "$BIN/dataset-gen" "$@"; }
trainer() { "$BIN/trainer" "$@"; }

times="$work/.times"
: >"$times"
step() { # step NAME COMMAND...: run and record the wall time
    local name=$1 start end
    shift
    echo "== $name" >&2
    start=$(date +%s%N)
    "$@"
    end=$(date +%s%N)
    local ds=$(((end - start) / 100000000))
    printf '| %s | %d.%d s |\n' "$name" $((ds / 10)) $((ds % 10)) >>"$times"
}

base_config="$work/train-config.toml"
if [[ -n ${BRICKLAY_TRAIN_CONFIG:-} ]]; then
    cp "$BRICKLAY_TRAIN_CONFIG" "$base_config"
else
    trainer config >"$base_config"
fi
bc_config="$work/baseline-config.toml"
sed 's/^mode = .*/mode = "multitask-bc"/' "$base_config" >"$bc_config"
grep -q '^mode = "multitask-bc"' "$bc_config" || { echo "pipeline: $base_config has no top-level mode key" >&2; exit 2; }

step "generate (preset $preset)" gen generate --preset "$preset" --seed "$seed" --out "$work/dataset"
step "validate" gen validate "$work/dataset"
trainer inspect --dataset "$work/dataset"
step "train MAML ($epochs epochs)" trainer train --dataset "$work/dataset" --out "$work/train" \
    --config "$base_config" --epochs "$epochs" --seed "$seed"
step "train multi-task BC baseline ($epochs epochs)" trainer train --dataset "$work/dataset" \
    --out "$work/baseline" --config "$bc_config" --epochs "$epochs" --seed "$seed"
step "evaluate open-loop" trainer eval --run "$work/train" --baseline "$work/baseline" \
    --dataset "$work/dataset" --mode open-loop --seed "$seed"
step "evaluate closed-loop" trainer eval --run "$work/train" --baseline "$work/baseline" \
    --dataset "$work/dataset" --mode closed-loop --seed "$seed" --out "$work/train/closed-loop"

{
    echo "# bricklay pipeline report (preset $preset, $epochs epochs, seed $seed)"
    echo
    echo "| step | wall time |"
    echo "|---|---|"
    cat "$times"
    echo
    echo "## Dataset"
    echo
    echo '```'
    gen stats "$work/dataset"
    echo '```'
    echo
    echo "## Training (last epoch of metrics.csv)"
    echo
    echo '```'
    head -1 "$work/train/metrics.csv"
    tail -1 "$work/train/metrics.csv"
    echo '```'
    echo
    sed 's/^#/##/' "$work/train/eval.md"
    echo
    sed 's/^#/##/' "$work/train/closed-loop/eval.md"
} >"$work/report.md"
rm -f "$times"
echo "pipeline: done — $work/report.md (dataset card $work/dataset/README.md)"
