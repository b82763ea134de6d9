# The two protocols in which the design must come from the shots, on the paper
# preset (seed 0) with the config of paper-20-epochs (64 × 36, 16 frames per
# trajectory per meta-step, 20 epochs), training seed 0:
#   holdout-wave/: holdout_class = "wave" (train and validate on the other four
#                  classes, test on all 80 wave tasks);
#   no-design-params/: [policy] inputs = "no-design-params" (no wall parameters,
#                  no target seen from the TCP; the target pose stays).
# Each: maml and a multi-task BC baseline of the same protocol, evaluated open-
# and closed-loop with eval seed 0 (maml, meta-init, multitask-bc, bc-finetuned
# on the same shots and rollouts).
# Run by scripts/results.sh (it sets BIN and WORK); about 80 min on 2 cores.
set -euo pipefail
export RAYON_NUM_THREADS=2
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
base='image_downscale = 2\nframes_per_trajectory = 16\nepochs = 20\n'
printf "${base}holdout_class = \"wave\"\n" >"$WORK/holdout-wave.toml"
printf "${base}[policy]\ninputs = \"no-design-params\"\n" >"$WORK/no-design-params.toml"
for p in holdout-wave no-design-params; do
    for mode in maml multitask-bc; do
        run=$WORK/$p/$mode/train
        cfg=$WORK/$p.toml
        if [ "$mode" = multitask-bc ]; then
            cfg=$WORK/$p.bc.toml
            { printf 'mode = "multitask-bc"\n'; cat "$WORK/$p.toml"; } >"$cfg"
        fi
        [ -f "$run/checkpoint-0020.json" ] ||
            "$BIN/trainer" train --dataset "$WORK/dataset" --out "$run" --config "$cfg" --seed 0
    done
    for m in open-loop closed-loop; do
        out=$WORK/$p/$m
        [ -f "$out/eval.json" ] || "$BIN/trainer" eval --run "$WORK/$p/maml/train" \
            --baseline "$WORK/$p/multitask-bc/train" --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$out"
    done
done
