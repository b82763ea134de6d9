# The held-out wave class on the main job's preset (quick), under this build's
# rules: MAML and the multi-task BC baseline trained with holdout_class = "wave"
# (train and validation tasks of the other four classes) on the earlier main-job
# config (`all`: main-job-3-seeds/train-config.toml) and on the current one
# (`state-only`: configs/quick-train.toml, the pick sees only the robot), and
# evaluated closed loop on every wave wall of the dataset (20 walls × 10
# rollouts, 5 shots), per seed 0 and 1 (SEEDS overrides). Run by
# scripts/results.sh (it sets BIN and WORK); MAML and BC side by side, one
# thread each; about 12 min per seed on 2 cores.
set -euo pipefail
for s in ${SEEDS:-0 1}; do
    w=$WORK/seed-$s
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" --jobs 1 >&2
    for variant in "all docs/results/main-job-3-seeds/train-config.toml" "state-only configs/quick-train.toml"; do
        read -r name base <<<"$variant"
        { echo 'holdout_class = "wave"'; cat "$base"; } >"$w/$name.toml"
        "$BIN/trainer" config --from "$w/$name.toml" --mode multitask-bc >"$w/$name-bc.toml"
        [ -f "$w/$name-bc/checkpoint-0150.json" ] || RAYON_NUM_THREADS=1 "$BIN/trainer" train --dataset "$w/dataset" \
            --out "$w/$name-bc" --config "$w/$name-bc.toml" --seed "$s" >"$w/$name-bc.log" 2>&1 &
        [ -f "$w/$name/checkpoint-0150.json" ] || RAYON_NUM_THREADS=1 "$BIN/trainer" train --dataset "$w/dataset" \
            --out "$w/$name" --config "$w/$name.toml" --seed "$s" >"$w/$name.log" 2>&1
        wait
        [ -f "$w/$name/wave/eval.json" ] || RAYON_NUM_THREADS=1 "$BIN/trainer" eval --run "$w/$name" \
            --baseline "$w/$name-bc" --dataset "$w/dataset" --mode closed-loop --rollouts 10 --seed "$s" \
            --holdout-class wave --out "$w/$name/wave" >>"$w/$name.log" 2>&1
    done
done
