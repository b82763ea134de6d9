# Is the image's resolution what the no-design protocol lacks? The maml and
# bc runs of adaptation-no-design (the no-design protocol, training-partition
# statistics, the main job's config, Table 1's inner loop), seed 0, trained
# again at the dataset's full 64 × 36 (image_downscale = 1) instead of 32 × 18,
# and evaluated as there: closed loop on the 18 validation and 10 test walls,
# 10 rollouts each, bc as maml's baseline. Run by scripts/results.sh (it sets
# BIN and WORK); the two runs side by side, one thread each. SEEDS overrides
# the seed (default 0).
set -euo pipefail
for s in ${SEEDS:-0}; do
    w=$WORK/seed-$s
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" --jobs 1 >&2
    export RAYON_NUM_THREADS=1
    pids=()
    for variant in maml bc; do
        {
            [ "$variant" = bc ] && echo 'mode = "multitask-bc"'
            echo 'normaliser_stats = "train-partition"'
            grep -v '^image_downscale' configs/quick-train.toml
            echo 'inputs = "no-design"'
        } | sed '1i image_downscale = 1' >"$w/$variant.toml"
        [ -f "$w/$variant/checkpoint-0150.json" ] || "$BIN/trainer" train --dataset "$w/dataset" \
            --out "$w/$variant" --config "$w/$variant.toml" --seed "$s" >"$w/$variant.log" 2>&1 &
        pids+=($!)
    done
    for p in "${pids[@]}"; do wait "$p"; done
    for split in val test; do
        [ -f "$w/maml/$split/eval.json" ] || "$BIN/trainer" eval --run "$w/maml" --baseline "$w/bc" \
            --dataset "$w/dataset" --split "$split" --mode closed-loop --rollouts 10 --seed "$s" \
            --out "$w/maml/$split" >>"$w/maml.log" 2>&1 &
    done
    wait
done
