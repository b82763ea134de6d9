# Does adaptation matter when the design is only in the images and the shots?
# The `no-design` protocol (the policy sees no wall parameters, no target pose
# and no target seen from the TCP) with the normaliser's statistics from the
# training partition alone, on the main job's config otherwise
# (configs/quick-train.toml: the quick preset, 150 epochs, the state-only pick),
# seeds 0, 1, 2 (each its own dataset and training seed; SEEDS overrides).
# Learners, each trained from scratch with the same seed and schedule:
#   maml        Table 1's inner loop (1 step, inner_lr 0.0011, clipped to 2.0)
#   maml-lr0.01 the same with inner_lr 0.01
#   maml-lr0.1  the same with inner_lr 0.1
#   anil-lr0.1  inner_lr 0.1 on the fully connected layers only (ANIL)
#   bc          multi-task BC (the baseline)
# Each MAML variant is evaluated with bc as its baseline, so bc-finetuned is
# BC fine-tuned on the same shots with that variant's inner loop (same steps,
# learning rate, parameters and frames: matched compute at test time).
# Closed loop on the 18 validation walls (where a learner's inner loop and
# the fine-tuning budget are chosen) and the 10 test walls, 10 rollouts each,
# and the 10 test walls built whole (`--mode wall`); summary.py reduces the
# evaluations to summary.json. Run by scripts/results.sh (it sets BIN and
# WORK); seeds side by side, one thread each.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
config() { # VARIANT: its top-level keys, then the main job's config, then the protocol's [policy] key
    case $1 in
    maml) ;;
    maml-lr0.01) echo 'inner_lr = 0.01' ;;
    maml-lr0.1) echo 'inner_lr = 0.1' ;;
    anil-lr0.1) printf 'inner_lr = 0.1\ninner_params = "head"\n' ;;
    bc) echo 'mode = "multitask-bc"' ;;
    esac
    echo 'normaliser_stats = "train-partition"'
    cat configs/quick-train.toml
    echo 'inputs = "no-design"'
}
evaluate() { # RUN SPLIT SEED OUT ARGS...
    local run=$1 split=$2 s=$3 out=$4
    shift 4
    [ -f "$out/eval.json" ] || "$BIN/trainer" eval --run "$run" --dataset "$WORK/seed-$s/dataset" --split "$split" \
        --seed "$s" --out "$out" "$@" >>"$run.log" 2>&1
}
one_seed() {
    local s=$1 w=$WORK/seed-$1
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" --jobs 1 >&2
    export RAYON_NUM_THREADS=1
    for variant in bc maml maml-lr0.01 maml-lr0.1 anil-lr0.1; do
        config "$variant" >"$w/$variant.toml"
        [ -f "$w/$variant/checkpoint-0150.json" ] || "$BIN/trainer" train --dataset "$w/dataset" \
            --out "$w/$variant" --config "$w/$variant.toml" --seed "$s" >"$w/$variant.log" 2>&1
    done
    for variant in maml maml-lr0.01 maml-lr0.1 anil-lr0.1; do
        local b=(--baseline "$w/bc")
        evaluate "$w/$variant" val "$s" "$w/$variant/val" --mode closed-loop --rollouts 10 "${b[@]}"
        evaluate "$w/$variant" test "$s" "$w/$variant/test" --mode closed-loop --rollouts 10 "${b[@]}"
        evaluate "$w/$variant" test "$s" "$w/$variant/test-wall" --mode wall "${b[@]}"
    done
}
pids=()
for s in ${SEEDS:-0 1 2}; do
    one_seed "$s" &
    pids+=($!)
done
for p in "${pids[@]}"; do wait "$p"; done
python3 "$here/summary.py" "$WORK" >"$WORK/summary.json"
