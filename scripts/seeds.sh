#!/usr/bin/env bash
# Train and evaluate N training seeds of one config, then aggregate them.
#
#   scripts/seeds.sh --dataset DIR --out OUT [--seeds 3] [--config train.toml]
#                    [--baseline-config bc.toml] [--modes "open-loop closed-loop"]
#                    [--eval-seed 0] [--shots 5] [--rollouts 5] [--epochs N]
#
# For each seed s = 0 … N−1: OUT/seed-s/train (trainer train --seed s), with
# --baseline-config also OUT/seed-s/baseline (a multitask-bc run, same seed), and
# one evaluation per mode in OUT/seed-s/<mode> (the same --eval-seed for every
# training seed, so every seed is scored on the same shots and rollouts). Then
# OUT/aggregate-<mode>/aggregate.{json,md}: per policy and setting the mean over
# seeds, each seed's value and a 95 % t interval (trainer aggregate).
# A run that already has checkpoints is resumed (a finished one is kept as it
# is), so an interrupted script continues where it stopped.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

dataset="" out="" seeds=3 config="" baseline_config="" modes="open-loop closed-loop"
eval_seed=0 shots=5 rollouts=5 epochs=""
while [ $# -gt 0 ]; do
    case "$1" in
        --dataset) dataset=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        --seeds) seeds=$2; shift 2 ;;
        --config) config=$2; shift 2 ;;
        --baseline-config) baseline_config=$2; shift 2 ;;
        --modes) modes=$2; shift 2 ;;
        --eval-seed) eval_seed=$2; shift 2 ;;
        --shots) shots=$2; shift 2 ;;
        --rollouts) rollouts=$2; shift 2 ;;
        --epochs) epochs=$2; shift 2 ;;
        -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
        *) echo "error: unknown argument \`$1\` (see --help)" >&2; exit 2 ;;
    esac
done
[ -n "$dataset" ] && [ -n "$out" ] || { echo "error: --dataset and --out are required (see --help)" >&2; exit 2; }
case "$seeds" in ''|*[!0-9]*|0) echo "error: --seeds $seeds: must be a whole number ≥ 1" >&2; exit 2 ;; esac

. scripts/build.sh
train_args=()
[ -n "$config" ] && train_args+=(--config "$config")
[ -n "$epochs" ] && train_args+=(--epochs "$epochs")

# Train RUN with seed S (resuming a run that has checkpoints).
train_seed() {
    local run=$1 seed=$2
    shift 2
    local resume=()
    ls "$run"/checkpoint-*.json >/dev/null 2>&1 && resume=(--resume)
    "$BIN/trainer" train --dataset "$dataset" --out "$run" --seed "$seed" "$@" "${resume[@]}"
}

for ((s = 0; s < seeds; s++)); do
    dir="$out/seed-$s"
    echo "== seed $s: train" >&2
    train_seed "$dir/train" "$s" "${train_args[@]}"
    baseline=()
    if [ -n "$baseline_config" ]; then
        echo "== seed $s: baseline" >&2
        bargs=(--config "$baseline_config")
        [ -n "$epochs" ] && bargs+=(--epochs "$epochs")
        train_seed "$dir/baseline" "$s" "${bargs[@]}"
        baseline=(--baseline "$dir/baseline")
    fi
    for mode in $modes; do
        echo "== seed $s: eval $mode" >&2
        "$BIN/trainer" eval --run "$dir/train" "${baseline[@]}" --dataset "$dataset" --mode "$mode" \
            --shots "$shots" --rollouts "$rollouts" --seed "$eval_seed" --out "$dir/$mode"
    done
done
for mode in $modes; do
    reports=()
    for ((s = 0; s < seeds; s++)); do reports+=("$out/seed-$s/$mode/eval.json"); done
    "$BIN/trainer" aggregate "${reports[@]}" --out "$out/aggregate-$mode"
done
