# Does adaptation matter when the design is only in the images and the shots?
# The `no-design` protocol (the policy sees no wall parameters, no target pose
# and no target seen from the TCP) with the normaliser's statistics from the
# training partition alone, on the main job's config otherwise
# (configs/quick-train.toml: the quick preset, 150 epochs, the state-only pick),
# seeds 0, 1, 2 (each its own dataset and training seed; SEEDS overrides).
# Learners, each trained from scratch with the same seed and schedule:
#   maml        Table 1's inner loop (1 step, inner_lr 0.0011, clipped to 2.0)
#   maml-lr0.1  the same with inner_lr 0.1
#   anil-lr0.1  inner_lr 0.1 on the fully connected layers only (ANIL)
#   bt-lr0.1    inner_lr 0.1 with a bias transformation of 16 (MIL)
#   bc          multi-task BC (the baseline)
#   contextual  the shots encoded into a 32-vector the policy reads (no
#               gradient step at test time), evaluated alone on the same
#               tasks, shots and rollouts
# Each MAML variant is evaluated with bc as its baseline, so bc-finetuned is
# BC fine-tuned on the same shots with that variant's inner loop (same steps,
# learning rate, parameters and frames: matched compute at test time).
# BC's fine-tuning budget is also tuned: bc alone, fine-tuned with 5 or 20
# steps at 0.01 and 5 steps at 0.1 (`eval --adapt-steps --adapt-lr`).
# Closed loop on the 18 validation walls first, every seed; then the choice,
# by mean validation success over seeds (choose.py: the best MAML-family
# learner, and the best fine-tuning budget of all those BC was evaluated
# with); then the 10 test walls, 10 rollouts each, and the 10 test walls
# built whole (`--mode wall`), for every learner (walls: the chosen one),
# the contextual baseline and BC at the chosen budget; and, open loop with
# `--adaptation-loss`, each adapted policy's BC loss on every test task's
# rollout trials before and after adaptation (test-loss/);
# summary.py reduces the evaluations to summary.json. Run by
# scripts/results.sh (it sets BIN and WORK); seeds side by side, one thread each.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
config() { # VARIANT: its top-level keys, then the main job's config, then the protocol's [policy] key
    case $1 in
    maml) ;;
    maml-lr0.1) echo 'inner_lr = 0.1' ;;
    anil-lr0.1) printf 'inner_lr = 0.1\ninner_params = "head"\n' ;;
    bt-lr0.1) echo 'inner_lr = 0.1' ;;
    bc) echo 'mode = "multitask-bc"' ;;
    contextual) echo 'mode = "contextual"' ;;
    esac
    echo 'normaliser_stats = "train-partition"'
    cat configs/quick-train.toml
    echo 'inputs = "no-design"'
    case $1 in
    bt-lr0.1) echo 'bias_transformation = 16' ;;
    contextual) echo 'context = 32' ;;
    esac
}
LEARNERS="maml maml-lr0.1 anil-lr0.1 bt-lr0.1"
BUDGETS="5:0.01 20:0.01 5:0.1"
evaluate() { # RUN SPLIT SEED OUT ARGS...
    local run=$1 split=$2 s=$3 out=$4
    shift 4
    [ -f "$out/eval.json" ] || "$BIN/trainer" eval --run "$run" --dataset "$WORK/seed-$s/dataset" --split "$split" \
        --seed "$s" --out "$out" "$@" >>"$run.log" 2>&1
}
train_and_validate() { # SEED
    local s=$1 w=$WORK/seed-$1
    mkdir -p "$w"
    [ -d "$w/dataset" ] || "$BIN/dataset-gen" generate --preset quick --seed "$s" --out "$w/dataset" --jobs 1 >&2
    export RAYON_NUM_THREADS=1
    for variant in bc $LEARNERS contextual; do
        config "$variant" >"$w/$variant.toml"
        [ -f "$w/$variant/checkpoint-0150.json" ] || "$BIN/trainer" train --dataset "$w/dataset" \
            --out "$w/$variant" --config "$w/$variant.toml" --seed "$s" >"$w/$variant.log" 2>&1
        case $variant in
        bc) ;;
        contextual) evaluate "$w/$variant" val "$s" "$w/$variant/val" --mode closed-loop --rollouts 10 ;;
        *) evaluate "$w/$variant" val "$s" "$w/$variant/val" --mode closed-loop --rollouts 10 --baseline "$w/bc" ;;
        esac
    done
    for b in $BUDGETS; do
        evaluate "$w/bc" val "$s" "$w/bc/val-steps${b%:*}-lr${b#*:}" --mode closed-loop --rollouts 10 \
            --adapt-steps "${b%:*}" --adapt-lr "${b#*:}"
    done
}
test_all() { # SEED CHOSEN_LEARNER CHOSEN_BUDGET (a val-* folder name of bc, or a learner whose inner loop it is)
    local s=$1 learner=$2 chosen=$3 w=$WORK/seed-$1
    export RAYON_NUM_THREADS=1
    for variant in $LEARNERS; do
        evaluate "$w/$variant" test "$s" "$w/$variant/test" --mode closed-loop --rollouts 10 --baseline "$w/bc"
        # The inner loop's effect per test task: the BC loss on the rollout trials' recorded frames.
        evaluate "$w/$variant" test "$s" "$w/$variant/test-loss" --mode open-loop --rollouts 10 --baseline "$w/bc" \
            --adaptation-loss
    done
    evaluate "$w/$learner" test "$s" "$w/$learner/test-wall" --mode wall --baseline "$w/bc"
    [ "$chosen" = "$learner" ] || case $chosen in
    val-*) ;;
    *) evaluate "$w/$chosen" test "$s" "$w/$chosen/test-wall" --mode wall --baseline "$w/bc" ;;
    esac
    evaluate "$w/contextual" test "$s" "$w/contextual/test" --mode closed-loop --rollouts 10
    evaluate "$w/contextual" test "$s" "$w/contextual/test-wall" --mode wall
    case $chosen in
    val-steps*)
        local steps=${chosen#val-steps} lr
        lr=${steps#*-lr}
        steps=${steps%-lr*}
        evaluate "$w/bc" test "$s" "$w/bc/test-steps$steps-lr$lr" --mode closed-loop --rollouts 10 \
            --adapt-steps "$steps" --adapt-lr "$lr"
        evaluate "$w/bc" test "$s" "$w/bc/test-wall-steps$steps-lr$lr" --mode wall --adapt-steps "$steps" --adapt-lr "$lr"
        ;;
    esac
}
in_parallel() { # FUNCTION ARGS...: FUNCTION SEED ARGS... for every seed, side by side
    local f=$1 pids=()
    shift
    for s in ${SEEDS:-0 1 2}; do
        "$f" "$s" "$@" &
        pids+=($!)
    done
    for p in "${pids[@]}"; do wait "$p"; done
}
in_parallel train_and_validate
chosen=$(python3 "$here/choose.py" "$WORK" $LEARNERS -- $BUDGETS)
echo "chosen on validation: $chosen" >&2
in_parallel test_all "$(echo "$chosen" | sed -n 's/^maml //p')" "$(echo "$chosen" | sed -n 's/^bc-finetuned //p')"
python3 "$here/summary.py" "$WORK" >"$WORK/summary.json"
