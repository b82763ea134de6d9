# The main job (scripts/pipeline.sh) with seeds 0, 1 and 2: the quick preset
# generated with the seed, MAML and the multi-task BC baseline trained with
# $CONFIG and the seed (side by side, one thread each), and
# both evaluated open- and closed-loop with 10 rollouts per test wall and the
# seed — the same commands as the pipeline, so seed-0/ holds what
# `./scripts/pipeline.sh` writes. Each seed has its own dataset (its own test
# walls), so the seeds are not aggregated by `trainer aggregate` (it refuses
# evaluations of different datasets); the README's mean and t interval over the
# seeds are computed from these files.
# Run by scripts/results.sh (it sets BIN and WORK); about 6 min per seed on 2
# cores. SEEDS overrides the seeds (e.g. SEEDS=0 for one). CONFIG is the
# training config: by default this experiment's train-config.toml, the main
# job's configs/quick-train.toml as it was until the main job hid the design
# and the image from the pick (policy.pick_inputs = "state-only").
set -euo pipefail
CONFIG=${CONFIG:-docs/results/main-job-3-seeds/train-config.toml}
for s in ${SEEDS:-0 1 2}; do
    w=$WORK/seed-$s
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" >&2
    cp "$CONFIG" "$w/train-config.toml"
    "$BIN/trainer" config --from "$CONFIG" --mode multitask-bc >"$w/baseline-config.toml"
    [ -f "$w/baseline/checkpoint-0150.json" ] || RAYON_NUM_THREADS=1 "$BIN/trainer" train --dataset "$w/dataset" \
        --out "$w/baseline" --config "$w/baseline-config.toml" --seed "$s" >"$w/baseline.log" 2>&1 &
    [ -f "$w/train/checkpoint-0150.json" ] || RAYON_NUM_THREADS=1 "$BIN/trainer" train --dataset "$w/dataset" \
        --out "$w/train" --config "$w/train-config.toml" --seed "$s" >&2
    wait
    [ -f "$w/train/eval.json" ] || "$BIN/trainer" eval --run "$w/train" --baseline "$w/baseline" \
        --dataset "$w/dataset" --mode open-loop --rollouts 10 --seed "$s" >&2
    [ -f "$w/train/closed-loop/eval.json" ] || "$BIN/trainer" eval --run "$w/train" --baseline "$w/baseline" \
        --dataset "$w/dataset" --mode closed-loop --rollouts 10 --seed "$s" --out "$w/train/closed-loop" >&2
done
