# One round of DAgger on the main job (the quick preset, MAML, the main job's
# config until it hid the design and the image from the pick:
# main-job-3-seeds/train-config.toml), per seed: the round-0 policy is the main job's (the commands of
# main-job-3-seeds/experiment.sh, MAML only); it is rolled out closed loop on the
# 72 training walls (10 rollouts each, strict setting) with its visited states
# recorded; `dataset-gen relabel` labels them with the planner's corrections
# into a child dataset; MAML is trained again from scratch on the child with the
# same config, seed and schedule; both policies are evaluated closed loop on the
# same 10 test walls with the same shots and rollouts (the child's test tasks
# hold only the parent's episodes), so the rounds pair rollout by rollout.
# Run by scripts/results.sh (it sets BIN and WORK); seeds run side by side, one
# thread each; about 20 min on 2 cores. SEEDS overrides the seeds.
set -euo pipefail
one_seed() {
    local s=$1 w=$WORK/seed-$1
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" --jobs 1 >&2
    cp docs/results/main-job-3-seeds/train-config.toml "$w/train-config.toml"
    export RAYON_NUM_THREADS=1
    [ -f "$w/round-0/checkpoint-0150.json" ] || "$BIN/trainer" train --dataset "$w/dataset" \
        --out "$w/round-0" --config "$w/train-config.toml" --seed "$s" >"$w/round-0.log" 2>&1
    [ -f "$w/round-0/test/eval.json" ] || "$BIN/trainer" eval --run "$w/round-0" --dataset "$w/dataset" \
        --mode closed-loop --rollouts 10 --seed "$s" --out "$w/round-0/test" >>"$w/round-0.log" 2>&1
    [ -f "$w/round-0/visited.parquet" ] || "$BIN/trainer" eval --run "$w/round-0" --dataset "$w/dataset" \
        --split train --mode closed-loop --rollouts 10 --seed "$s" --out "$w/round-0/train-walls" \
        --record-states "$w/round-0/visited.parquet" >>"$w/round-0.log" 2>&1
    # Two experts, each a round of its own from the same visited states: the
    # column radius (how far from the pick's or the target's vertical the
    # expert still descends straight to it) of 20 mm (the open fingers'
    # travel, the default) and of 115 mm (the grasp's reach, half a brick).
    # Which one is kept is chosen on the 18 validation walls (round-1*/val).
    for variant in "1 20" "1-wide 115"; do
        local r radius
        read -r r radius <<<"$variant"
        [ -d "$w/dataset-$r" ] || "$BIN/dataset-gen" relabel --states "$w/round-0/visited.parquet" \
            --dataset "$w/dataset" --out "$w/dataset-$r" --column-radius-mm "$radius" --jobs 1 >"$w/relabel-$r.log" 2>&1
        # The round's record (meta/bricklay.json `relabelled`: states read, episodes
        # added, unrecoverable states with their reasons), kept as a result file.
        mkdir -p "$w/relabel-$r"
        python3 -c 'import json, sys; json.dump(json.load(open(sys.argv[1]))["relabelled"], open(sys.argv[2], "w"), indent=1)' \
            "$w/dataset-$r/meta/bricklay.json" "$w/relabel-$r/lineage.json"
        [ -f "$w/round-$r/checkpoint-0150.json" ] || "$BIN/trainer" train --dataset "$w/dataset-$r" \
            --out "$w/round-$r" --config "$w/train-config.toml" --seed "$s" >"$w/round-$r.log" 2>&1
        [ -f "$w/round-$r/val/eval.json" ] || "$BIN/trainer" eval --run "$w/round-$r" --dataset "$w/dataset-$r" \
            --split val --mode closed-loop --rollouts 10 --seed "$s" --out "$w/round-$r/val" >>"$w/round-$r.log" 2>&1
        [ -f "$w/round-$r/test/eval.json" ] || "$BIN/trainer" eval --run "$w/round-$r" --dataset "$w/dataset-$r" \
            --mode closed-loop --rollouts 10 --seed "$s" --out "$w/round-$r/test" >>"$w/round-$r.log" 2>&1
    done
    [ -f "$w/round-0/val/eval.json" ] || "$BIN/trainer" eval --run "$w/round-0" --dataset "$w/dataset" \
        --split val --mode closed-loop --rollouts 10 --seed "$s" --out "$w/round-0/val" >>"$w/round-0.log" 2>&1
    # A longer step budget (1.5 and 2 times the recorded trial's steps) on the
    # validation walls: do the relabelled policies, which run out of steps
    # carrying the brick, place it given more time?
    for b in 1.5 2; do
        for r in 0 1 1-wide; do
            local ds=$w/dataset
            [ "$r" = 0 ] || ds=$w/dataset-$r
            [ -f "$w/round-$r/val-budget-$b/eval.json" ] || "$BIN/trainer" eval --run "$w/round-$r" --dataset "$ds" \
                --split val --mode closed-loop --rollouts 10 --seed "$s" --step-budget "$b" \
                --out "$w/round-$r/val-budget-$b" >>"$w/round-$r.log" 2>&1
        done
    done
}
pids=()
for s in ${SEEDS:-0 1}; do
    one_seed "$s" &
    pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
