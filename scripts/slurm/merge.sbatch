#!/usr/bin/env bash
# Join the shards of generate-shard.sbatch into one dataset and validate it.
#
#   sbatch --dependency=afterok:ARRAY_JOB scripts/slurm/merge.sbatch SHARDS OUT
#
# The merged dataset equals the one a single unsharded `generate` writes (same
# config and seed), byte for byte; merge refuses a missing or foreign shard.
# DATASET_GEN: the binary (default: dataset-gen on PATH).
#SBATCH --job-name=bricklay-merge
#SBATCH --cpus-per-task=1
set -euo pipefail
[ $# -eq 2 ] || { echo "usage: sbatch merge.sbatch SHARDS OUT" >&2; exit 2; }
bin=${DATASET_GEN:-dataset-gen}
shopt -s nullglob
shards=("$1"/shard-*/)
[ ${#shards[@]} -gt 0 ] || { echo "error: $1: no shard-* folders" >&2; exit 1; }
"$bin" merge "$2" "${shards[@]%/}"
"$bin" validate "$2"
