#!/usr/bin/env bash
# Build and run the coverage-guided fuzz targets of fuzz/ (cargo fuzz, nightly):
#   gif             the GIF reader (validate, merge, the trainer's loader)
#   png16           the 16-bit depth PNG reader
#   parquet_tables  the parquet episode/task/frame readers behind validate
#   config_toml     the dataset TOML config parser and validation
#   train_toml      the training TOML config parser and validation
#   checkpoint      the checkpoint loader (sidecar JSON, safetensors tensors)
# Each starts from real files of datasets/sample (and datasets/sample.toml) and
# keeps its corpus under ~/.cache/bricklay/fuzz-corpus/<target>.
#
#   scripts/fuzz.sh                         # every target, 60 s each
#   scripts/fuzz.sh -max_total_time=600     # every target, 10 min each
#   scripts/fuzz.sh -runs=100000 gif png16  # chosen targets, a number of runs
#
# Findings land in fuzz/artifacts/<target>/; rerun one with
#   cargo +nightly fuzz run <target> fuzz/artifacts/<target>/<file>
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
export CARGO_TARGET_DIR="${BRICKLAY_FUZZ_TARGET:-$HOME/.cache/bricklay/fuzz-target}"
corpus_root="${BRICKLAY_FUZZ_CORPUS:-$HOME/.cache/bricklay/fuzz-corpus}"

args=()
targets=()
for a in "$@"; do
    case "$a" in
        -*) args+=("$a") ;;
        *) targets+=("$a") ;;
    esac
done
[ ${#args[@]} -gt 0 ] || args=(-max_total_time=60)
[ ${#targets[@]} -gt 0 ] || targets=(gif png16 parquet_tables config_toml train_toml checkpoint)

command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
s=datasets/sample
# The workspace's own build (scripts/build.sh), not the fuzz one.
bin="${BRICKLAY_BIN:-$HOME/.cache/bricklay/target/release}"
seed() {
    local t=$1 dir="$corpus_root/$1"
    mkdir -p "$dir"
    case "$t" in
        gif) for f in "$s"/videos/*/chunk-000/file-00[0-3].gif; do cp "$f" "$dir/$(basename "$(dirname "$(dirname "$f")")")-$(basename "$f")"; done ;;
        parquet_tables) cp "$s"/meta/tasks.parquet "$s"/meta/episodes/chunk-000/file-000.parquet "$dir"/
                        cp "$s"/data/chunk-000/file-000.parquet "$dir"/data-file-000.parquet ;;
        config_toml) cp datasets/sample.toml "$dir"/ ;;
        train_toml)
            printf 'epochs = 20\nimage_downscale = 2\nframes_per_trajectory = 16\n' >"$dir/paper-20.toml"
            printf 'mode = "multitask-bc"\nholdout_class = "wave"\nstate_noise_rad = 0.0\n[policy]\ninputs = "no-design"\nchannels = [4, 8, 8, 8]\nhidden = 16\n' \
                >"$dir/protocols.toml" ;;
        checkpoint)
            # A real checkpoint of the small policy the target loads (fuzz_targets/checkpoint.rs):
            # its sidecar behind a 0 byte, its tensors behind a 1.
            if [ -z "$(ls -A "$dir")" ]; then
                local tmp; tmp=$(mktemp -d)
                printf 'epochs = 1\nsupport = 1\nquery = 1\nframes_per_trajectory = 2\nimage_downscale = 8\n[policy]\nchannels = [2, 2, 2, 2]\nhidden = 4\nse_reduction = 2\n' \
                    >"$tmp/small.toml"
                "$bin/trainer" train --dataset "$s" --out "$tmp/run" --config "$tmp/small.toml" --seed 0 \
                    --cache-dir "$tmp/cache" >/dev/null 2>&1
                { printf '\0'; cat "$tmp/run/checkpoint-0001.json"; } >"$dir/sidecar"
                { printf '\1'; cat "$tmp/run/checkpoint-0001.safetensors"; } >"$dir/tensors"
                rm -rf "$tmp"
            fi ;;
        png16)
            # 16-bit depth PNGs: the images of a --depth-png16 run of the sample's config.
            if [ -z "$(ls -A "$dir")" ]; then
                local tmp; tmp=$(mktemp -d)
                "$bin/dataset-gen" \
                    synthetic --out "$tmp/d" --tasks 1 --trials 1 --frames 4 --depth-png16 >/dev/null
                python3 - "$tmp/d/data/chunk-000/file-000.parquet" "$dir" <<'PY' || true
import sys
data = open(sys.argv[1], "rb").read()
start = 0
n = 0
while True:
    i = data.find(b"\x89PNG\r\n\x1a\n", start)
    if i < 0:
        break
    j = data.find(b"IEND", i)
    if j < 0:
        break
    open(f"{sys.argv[2]}/frame-{n}.png", "wb").write(data[i:j + 8])
    n += 1
    start = j
PY
                rm -rf "$tmp"
            fi ;;
    esac
}

for t in "${targets[@]}"; do
    seed "$t"
    echo "== fuzz $t ${args[*]}" >&2
    BRICKLAY_FUZZ_TMP="${TMPDIR:-/tmp}" cargo +nightly fuzz run --fuzz-dir fuzz "$t" "$corpus_root/$t" -- "${args[@]}"
done
