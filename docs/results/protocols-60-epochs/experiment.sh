# protocols-20-epochs on the paper's schedule (60 epochs): holdout_class = "wave"
# and [policy] inputs = "no-design-params", each maml and its multitask-bc
# baseline, training seed 0, evaluated open and closed loop with eval seed 0
# (closed-loop-maml/: maml and meta-init alone, before the baseline is trained).
# A run folder that stops short of epoch 60 (e.g. protocols-20-epochs' runs copied
# here) is resumed: a resumed run equals one trained in one go.
# Run by scripts/results.sh (it sets BIN and WORK); about 70 min on 2 cores.
set -euo pipefail
export RAYON_NUM_THREADS=2
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
base='image_downscale = 2\nframes_per_trajectory = 16\nepochs = 60\n'
printf "${base}holdout_class = \"wave\"\n" >"$WORK/holdout-wave.toml"
printf "${base}[policy]\ninputs = \"no-design-params\"\n" >"$WORK/no-design-params.toml"
for p in holdout-wave no-design-params; do
    for mode in maml multitask-bc; do
        if [ "$mode" = multitask-bc ] && [ ! -f "$WORK/$p/closed-loop-maml/eval.json" ]; then
            "$BIN/trainer" eval --run "$WORK/$p/maml/train" --dataset "$WORK/dataset" --mode closed-loop --seed 0 \
                --out "$WORK/$p/closed-loop-maml"
        fi
        run=$WORK/$p/$mode/train
        cfg=$WORK/$p.toml
        if [ "$mode" = multitask-bc ]; then
            cfg=$WORK/$p.bc.toml
            { printf 'mode = "multitask-bc"\n'; cat "$WORK/$p.toml"; } >"$cfg"
        fi
        if [ ! -f "$run/checkpoint-0060.json" ]; then
            if [ -d "$run" ]; then resume=--resume; else resume="--seed 0"; fi
            "$BIN/trainer" train --dataset "$WORK/dataset" --out "$run" --config "$cfg" $resume
        fi
    done
    for m in open-loop closed-loop; do
        out=$WORK/$p/$m
        [ -f "$out/eval.json" ] || "$BIN/trainer" eval --run "$WORK/$p/maml/train" \
            --baseline "$WORK/$p/multitask-bc/train" --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$out"
    done
done
