#!/usr/bin/env bash
# The main job, the whole pipeline on one preset (default: the embedded `quick`):
# generate → validate → train (MAML, and the multi-task BC baseline, side by
# side) → evaluate on the held-out test walls open-loop and closed-loop →
# report.md and report.html.
#
#   scripts/pipeline.sh [WORK_DIR]      (default: runs/default)
#
# Settings (environment):
#   BRICKLAY_PRESET   generator preset (tiny | small | quick | paper)  [quick]
#   BRICKLAY_TRAIN_CONFIG  a trainer TOML config (both runs; the baseline
#                     gets mode = "multitask-bc" on top)  [configs/quick-train.toml;
#                     with another preset: Table 1's defaults]
#   BRICKLAY_EPOCHS   training epochs (both runs)          [the config's]
#   BRICKLAY_ROLLOUTS rollouts per test wall (of the trials not used as shots) [10]
#   BRICKLAY_SEED     generator, training and evaluation seed  [0]
#
# Writes into WORK_DIR: dataset/ (LeRobot v3.0 layout), dataset.run.json (the
# generator's run report), dataset-figures/ (design space, episode lengths),
# train/ (the MAML run: metrics.csv, loss.png, checkpoints, eval.json, eval.md,
# figures), train/closed-loop/ (the closed-loop evaluation and its frame
# strips), baseline/ (the BC run; its log in baseline.log), report.md (what was
# trained, every step's wall time, the dataset summary, both evaluations and
# their figures) and report.html (the same as one self-contained page).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-runs/default}
preset=${BRICKLAY_PRESET:-quick}
seed=${BRICKLAY_SEED:-0}
rollouts=${BRICKLAY_ROLLOUTS:-10}
if [[ -e $work ]]; then
    echo "pipeline: $work exists; remove it or pass another folder" >&2
    exit 2
fi
mkdir -p "$work"
. scripts/build.sh
gen() { "$BIN/dataset-gen" "$@"; }
trainer() { "$BIN/trainer" "$@"; }

# Each step's wall time, `step<TAB>seconds` per line (the report's table).
times="$work/step-times.tsv"
: >"$times"
now() { date +%s%N; }
record() { # record NAME START_NS: append the step's wall time since START_NS
    local ms=$((($(now) - $2) / 1000000))
    printf '%s\t%d.%03d\n' "$1" $((ms / 1000)) $((ms % 1000)) >>"$times"
}
step() { # step NAME COMMAND...: run and record the wall time
    local name=$1 start
    shift
    echo "== $name" >&2
    start=$(now)
    "$@"
    record "$name" "$start"
}

base_config="$work/train-config.toml"
if [[ -n ${BRICKLAY_TRAIN_CONFIG:-} ]]; then
    cp "$BRICKLAY_TRAIN_CONFIG" "$base_config"
elif [[ $preset == quick ]]; then
    cp configs/quick-train.toml "$base_config"
else
    trainer config >"$base_config"
fi
# The baseline: the same config with the mode replaced.
bc_config="$work/baseline-config.toml"
trainer config --from "$base_config" --mode multitask-bc >"$bc_config"
epoch_args=()
[[ -n ${BRICKLAY_EPOCHS:-} ]] && epoch_args=(--epochs "$BRICKLAY_EPOCHS")
# The two trainings run side by side, each on half the cores (the results do not
# depend on the thread count).
cores=$(nproc)
threads=$((cores / 2 > 0 ? cores / 2 : 1))
each="$threads thread$([[ $threads == 1 ]] || echo s)"

step "generate (preset $preset)" gen generate --preset "$preset" --seed "$seed" --out "$work/dataset"
step "validate" gen validate "$work/dataset"
trainer inspect --dataset "$work/dataset"
gen stats "$work/dataset" --plots "$work/dataset-figures" | grep -v '^wrote ' >"$work/dataset-stats.txt"

echo "== train MAML and the multi-task BC baseline side by side ($each each; the baseline's log: $work/baseline.log)" >&2
bc_times="$work/.times-baseline"
start=$(now)
(
    RAYON_NUM_THREADS=$threads trainer train --dataset "$work/dataset" --out "$work/baseline" \
        --config "$bc_config" "${epoch_args[@]}" --seed "$seed" >"$work/baseline.log" 2>&1
    times=$bc_times record "train multi-task BC baseline ($each, beside MAML)" "$start"
) &
bc_pid=$!
RAYON_NUM_THREADS=$threads trainer train --dataset "$work/dataset" --out "$work/train" \
    --config "$base_config" "${epoch_args[@]}" --seed "$seed"
record "train MAML ($each, beside the baseline)" "$start"
if ! wait "$bc_pid"; then
    echo "pipeline: the baseline's training failed; its log:" >&2
    tail -20 "$work/baseline.log" >&2
    exit 1
fi
cat "$bc_times" >>"$times"
rm -f "$bc_times"
step "evaluate open-loop" trainer eval --run "$work/train" --baseline "$work/baseline" \
    --dataset "$work/dataset" --mode open-loop --rollouts "$rollouts" --seed "$seed"
step "evaluate closed-loop" trainer eval --run "$work/train" --baseline "$work/baseline" \
    --dataset "$work/dataset" --mode closed-loop --rollouts "$rollouts" --seed "$seed" --out "$work/train/closed-loop"

trainer report "$work" >/dev/null
echo "pipeline: done — $work/report.md, $work/report.html (dataset card $work/dataset/README.md)"
