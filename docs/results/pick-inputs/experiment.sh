# What the policy sees before the grasp (config `policy.pick_inputs`), on the
# main job (the quick preset, MAML, the main job's config until this
# experiment chose state-only: main-job-3-seeds/train-config.toml), per seed:
# round 0 is that config's MAML run (the same commands as dagger-main-job's
# round 0);
# `no-design` holds the wall parameters, the target pose and the target seen
# from the TCP at 0 while the gripper is open, `state-only` the image features
# too; each is trained from scratch with the same config otherwise, seed and
# schedule, and all three are evaluated closed loop on the same 18 validation
# walls (where the choice is made) and 10 test walls, 10 rollouts each, so
# they pair rollout by rollout (`trainer compare`), and build the 10 test walls
# whole (`--mode wall`). Round 0's validation
# rollouts are also written step by step (`--log-steps`) and reduced by
# descent.py to descent/summary.json: where the TCP is, step by step, during
# the pick. Run by scripts/results.sh (it sets BIN and WORK); seeds side by
# side, one thread each; about 15 min a seed on 2 cores. SEEDS overrides the
# seeds (default 0 1 2).
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
evaluate() { # RUN DATASET SPLIT SEED OUT [ARGS...]
    local run=$1 ds=$2 split=$3 s=$4 out=$5
    shift 5
    [ -f "$out/eval.json" ] || "$BIN/trainer" eval --run "$run" --dataset "$ds" --split "$split" \
        --mode closed-loop --rollouts 10 --seed "$s" --out "$out" "$@" >>"$run.log" 2>&1
}
one_seed() {
    local s=$1 w=$WORK/seed-$1
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" --jobs 1 >&2
    export RAYON_NUM_THREADS=1
    for variant in round-0 no-design state-only; do
        local cfg=$w/$variant.toml
        cp docs/results/main-job-3-seeds/train-config.toml "$cfg"
        [ "$variant" = round-0 ] || printf '\n[policy]\npick_inputs = "%s"\n' "$variant" >>"$cfg"
        [ -f "$w/$variant/checkpoint-0150.json" ] || "$BIN/trainer" train --dataset "$w/dataset" \
            --out "$w/$variant" --config "$cfg" --seed "$s" >"$w/$variant.log" 2>&1
        local log=()
        [ "$variant" != round-0 ] || log=(--log-steps "$w/round-0/val-steps.csv")
        evaluate "$w/$variant" "$w/dataset" val "$s" "$w/$variant/val" "${log[@]}"
        evaluate "$w/$variant" "$w/dataset" test "$s" "$w/$variant/test"
        # Whole test walls: the 5 shots' bricks laid by the expert's replay, the policy builds the other 10.
        [ -f "$w/$variant/test-wall/eval.json" ] || "$BIN/trainer" eval --run "$w/$variant" --dataset "$w/dataset" \
            --mode wall --seed "$s" --out "$w/$variant/test-wall" >>"$w/$variant.log" 2>&1
    done
    mkdir -p "$w/descent"
    python3 "$here/descent.py" "$w/round-0/val-steps.csv" "$w/round-0/val/eval.json" >"$w/descent/summary.json"
}
pids=()
for s in ${SEEDS:-0 1 2}; do
    one_seed "$s" &
    pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
