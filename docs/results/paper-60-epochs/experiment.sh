# The paper's schedule: the paper preset (seed 0), Table 1 (60 epochs) at
# 64 × 36 with 16 frames per trajectory per meta-step, the default config
# otherwise (state noise, gradient clipping, class-balanced meta-batches), three
# training seeds, each evaluated open loop, closed loop and on whole walls with
# eval seed 0 (the same shots and rollouts for every seed), then aggregated.
# expert-wall/ is the expert's replay in wall mode (it must complete every wall).
# A run folder that stops short of epoch 60 (e.g. paper-20-epochs' seed runs
# copied here) is resumed: a resumed run equals one trained in one go.
# Run by scripts/results.sh (it sets BIN and WORK); about 45 min on 2 cores.
set -euo pipefail
export RAYON_NUM_THREADS=2
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
printf 'image_downscale = 2\nframes_per_trajectory = 16\nepochs = 60\n' >"$WORK/train.toml"
for s in 0 1 2; do
    run=$WORK/seed-$s/train
    if [ ! -f "$run/checkpoint-0060.json" ]; then
        if [ -d "$run" ]; then resume=--resume; else resume="--seed $s"; fi
        "$BIN/trainer" train --dataset "$WORK/dataset" --out "$run" --config "$WORK/train.toml" $resume
    fi
    for m in open-loop closed-loop wall; do
        [ -f "$WORK/seed-$s/$m/eval.json" ] || "$BIN/trainer" eval --run "$run" \
            --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$WORK/seed-$s/$m"
    done
done
[ -f "$WORK/expert-wall/eval.json" ] || "$BIN/trainer" eval --run "$WORK/seed-0/train" --dataset "$WORK/dataset" \
    --mode wall --expert-only --seed 0 --out "$WORK/expert-wall"
for m in open-loop closed-loop wall; do # relative paths: they are recorded in aggregate.json
    (cd "$WORK" && "$BIN/trainer" aggregate seed-{0,1,2}/$m/eval.json --out "aggregate-$m")
done
