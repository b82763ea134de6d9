# Why closed-loop rollouts fail to grasp: the paper-20-epochs config (its A20/ is
# the reference) with one change each, three training seeds (0, 1, 2), eval seed 0,
# open and closed loop, aggregated:
#   no-state-noise/: state_noise_rad = 0 (no perturbed frames with corrective labels);
#   frames-8/:       frames_per_trajectory = 8 (the trainer's default) instead of 16.
# Run by scripts/results.sh (it sets BIN and WORK); about 30 min on 2 cores.
set -euo pipefail
export RAYON_NUM_THREADS=2
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
base='image_downscale = 2\nframes_per_trajectory = 16\nepochs = 20\n'
printf "${base}state_noise_rad = 0.0\n" >"$WORK/no-state-noise.toml"
printf 'image_downscale = 2\nframes_per_trajectory = 8\nepochs = 20\n' >"$WORK/frames-8.toml"
for v in no-state-noise frames-8; do
    for s in 0 1 2; do
        run=$WORK/$v/seed-$s/train
        [ -f "$run/checkpoint-0020.json" ] ||
            "$BIN/trainer" train --dataset "$WORK/dataset" --out "$run" --config "$WORK/$v.toml" --seed "$s"
        for m in open-loop closed-loop; do
            [ -f "$WORK/$v/seed-$s/$m/eval.json" ] || "$BIN/trainer" eval --run "$run" \
                --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$WORK/$v/seed-$s/$m"
        done
    done
    for m in open-loop closed-loop; do # relative paths: they are recorded in aggregate.json
        (cd "$WORK/$v" && "$BIN/trainer" aggregate seed-{0,1,2}/$m/eval.json --out "aggregate-$m")
    done
done
