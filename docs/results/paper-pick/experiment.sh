# The paper preset under this build's rules, seed 0 (one generation seed, one
# training seed): paper-60-epochs' config (Table 1, 60 epochs, 64 × 36, 16
# frames per trajectory) as it is (`all`) and with the pick blind to the image
# and the design (`state-only`, [policy] pick_inputs, chosen on the quick
# preset's validation walls in pick-inputs/), trained side by side (one thread
# each), each evaluated closed loop and on whole walls on the 20 test walls
# (5 shots, 5 rollouts, eval seed 0: the same shots and rollouts for both).
# Run by scripts/results.sh (it sets BIN and WORK); about 40 min on 2 cores.
set -euo pipefail
[ -d "$WORK/dataset" ] || "$BIN/dataset-gen" generate --preset paper --out "$WORK/dataset" >&2
for v in all state-only; do
    printf 'image_downscale = 2\nframes_per_trajectory = 16\nepochs = 60\n' >"$WORK/$v.toml"
    [ "$v" = all ] || printf '\n[policy]\npick_inputs = "%s"\n' "$v" >>"$WORK/$v.toml"
    [ -f "$WORK/$v/train/checkpoint-0060.json" ] || RAYON_NUM_THREADS=1 "$BIN/trainer" train --dataset "$WORK/dataset" \
        --out "$WORK/$v/train" --config "$WORK/$v.toml" --seed 0 >"$WORK/$v.log" 2>&1 &
done
wait
for v in all state-only; do
    for m in closed-loop wall; do
        [ -f "$WORK/$v/$m/eval.json" ] || "$BIN/trainer" eval --run "$WORK/$v/train" \
            --dataset "$WORK/dataset" --mode "$m" --seed 0 --out "$WORK/$v/$m" >>"$WORK/$v.log" 2>&1
    done
done
