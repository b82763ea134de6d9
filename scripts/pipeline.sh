#!/usr/bin/env bash
# The main job on the embedded default: write a dataset and validate it.
# (Until the simulator-backed generator lands, the dataset is the synthetic
# sample; the generate → validate → train → evaluate pipeline grows here.)
#
#   scripts/pipeline.sh [OUT_DIR]      (default: datasets/demo)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:-datasets/demo}
cargo build --release -q -p bricklay-dataset-gen
run() { cargo run --release -q -p bricklay-dataset-gen -- "$@"; }
if [[ -e $out ]]; then
    echo "pipeline: $out exists; remove it or pass another folder" >&2
    exit 2
fi
run sample --out "$out"
run validate "$out"
echo "pipeline: done; open $out/README.md for the dataset card"
