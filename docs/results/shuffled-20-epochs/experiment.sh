# The paper-20-epochs experiment with today's-before meta-batches: tasks shuffled
# without regard to class (task_sampling = "shuffled") instead of dealt one class
# at a time (the default, "class-balanced"). Same dataset, config otherwise,
# training seeds (0, 1, 2) and eval seed 0, so paper-20-epochs/A20 is its
# class-balanced twin.
# Run by scripts/results.sh (it sets BIN and WORK); about 15 min on 2 cores.
set -euo pipefail
export RAYON_NUM_THREADS=2
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
printf 'image_downscale = 2\nframes_per_trajectory = 16\nepochs = 20\ntask_sampling = "shuffled"\n' >"$WORK/train.toml"
for s in 0 1 2; do
    run=$WORK/seed-$s/train
    [ -f "$run/checkpoint-0020.json" ] ||
        "$BIN/trainer" train --dataset "$WORK/dataset" --out "$run" --config "$WORK/train.toml" --seed "$s"
    for m in open-loop closed-loop; do
        [ -f "$WORK/seed-$s/$m/eval.json" ] || "$BIN/trainer" eval --run "$run" \
            --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$WORK/seed-$s/$m"
    done
done
for m in open-loop closed-loop; do # relative paths: they are recorded in aggregate.json
    (cd "$WORK" && "$BIN/trainer" aggregate seed-{0,1,2}/$m/eval.json --out "aggregate-$m")
done
