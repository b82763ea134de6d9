# The paper preset (seed 0), Table 1 at 64 × 36 with 16 frames per trajectory
# per meta-step, the default config otherwise (state noise, gradient clipping,
# class-balanced meta-batches), trained 20 epochs (the paper: 60) with three
# training seeds; each run evaluated at epoch 10 (A/) and epoch 20 (A20/),
# open- and closed-loop (epoch 20 also on whole walls), with eval seed 0 (the same shots and rollouts for every
# training seed), then aggregated over the seeds.
# Run by scripts/results.sh (it sets BIN and WORK); about 45 min on 2 cores.
set -euo pipefail
export RAYON_NUM_THREADS=2
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
printf 'image_downscale = 2\nframes_per_trajectory = 16\nepochs = 20\n' >"$WORK/train.toml"
for s in 0 1 2; do
    run=$WORK/A/seed-$s/train
    [ -f "$run/checkpoint-0020.json" ] ||
        "$BIN/trainer" train --dataset "$WORK/dataset" --out "$run" --config "$WORK/train.toml" --seed "$s"
    for epoch in 10 20; do
        out=$WORK/A/seed-$s
        [ "$epoch" = 20 ] && out=$WORK/A20/seed-$s
        modes="open-loop closed-loop"
        [ "$epoch" = 20 ] && modes="$modes wall"
        for m in $modes; do
            [ -f "$out/$m/eval.json" ] || "$BIN/trainer" eval --run "$run" --epoch "$epoch" \
                --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$out/$m"
        done
    done
done
for p in A A20; do
    modes="open-loop closed-loop"
    [ "$p" = A20 ] && modes="$modes wall"
    for m in $modes; do # relative paths: they are recorded in aggregate.json
        (cd "$WORK/$p" && "$BIN/trainer" aggregate seed-{0,1,2}/$m/eval.json --out "aggregate-$m")
    done
done
