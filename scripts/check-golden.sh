#!/usr/bin/env bash
# Outputs that a refactoring must not change: the tiny preset (seed 0) generated,
# trained for 2 epochs (Table 1's config, seed 0, one thread and two) and
# evaluated open- and closed-loop (seed 0), hashed and compared with the hashes
# committed in tests/golden/tiny-seed0.sha256 — the dataset (its SHA256SUMS, which
# covers every file), the checkpoint's tensors, its sidecar and both eval.json.
#
#   scripts/check-golden.sh            # compare; exit 1 and name every file that differs
#   scripts/check-golden.sh --update   # write the hashes of this build (after a change
#                                      # that is meant to change results: say so in its commit)
#
# The bytes are those of this machine's CPU: candle's and gemm's kernels pick
# their instructions at run time, and a CPU with other vector units may round
# differently (README, "Reproducibility"); the file records the CPU it was made on.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
golden=tests/golden/tiny-seed0.sha256
update=0
[ "${1:-}" = --update ] && update=1
if [ -n "${BRICKLAY_BIN:-}" ]; then BIN=$BRICKLAY_BIN; else . scripts/build.sh; fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$BIN/dataset-gen" generate --preset tiny --seed 0 --out "$work/dataset" >/dev/null
for threads in 1 2; do
    RAYON_NUM_THREADS=$threads "$BIN/trainer" train --dataset "$work/dataset" --out "$work/run-$threads" \
        --epochs 2 --seed 0 --cache-dir "$work/cache" >/dev/null 2>&1
done
cmp -s "$work/run-1/checkpoint-0002.safetensors" "$work/run-2/checkpoint-0002.safetensors" ||
    { echo "FAIL check-golden: 1 and 2 threads trained different checkpoints" >&2; exit 1; }
for mode in open-loop closed-loop; do
    "$BIN/trainer" eval --run "$work/run-1" --dataset "$work/dataset" --mode "$mode" --seed 0 \
        --out "$work/$mode" --cache-dir "$work/cache" >/dev/null 2>&1
done
# The sidecar records the thread count and wall-clock times: hash it without them.
grep -v '"threads"\|"seconds' "$work/run-1/checkpoint-0002.json" >"$work/sidecar.json"
hashes=$(cd "$work" && sha256sum dataset/SHA256SUMS run-1/checkpoint-0002.safetensors sidecar.json \
    open-loop/eval.json closed-loop/eval.json)
cpu=$(grep -m1 '^model name' /proc/cpuinfo 2>/dev/null | sed 's/^model name\s*:\s*//' || true)
if [ $update = 1 ]; then
    { echo "# scripts/check-golden.sh --update, on: ${cpu:-unknown CPU}"; echo "$hashes"; } >"$golden"
    echo "check-golden: wrote $golden"
    exit 0
fi
[ -f "$golden" ] || { echo "FAIL check-golden: no $golden (make it with --update)" >&2; exit 1; }
if diff <(grep -v '^#' "$golden") <(echo "$hashes") >"$work/diff"; then
    echo "check-golden: dataset, checkpoint and evaluations identical to $golden"
else
    echo "FAIL check-golden: outputs differ from $golden (made on: $(sed -n 's/^# .*on: //p' "$golden"); this CPU: $cpu):" >&2
    grep '^[<>]' "$work/diff" >&2
    exit 1
fi
