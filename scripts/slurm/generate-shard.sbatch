#!/usr/bin/env bash
# One shard of a sharded `dataset-gen generate`, as a Slurm job array task.
#
#   sbatch --array=0-3 scripts/slurm/generate-shard.sbatch SHARDS [generate options...]
#
# Array task i writes shard i of the array's task count into SHARDS/shard-<ID>
# (`generate --shard auto` reads SLURM_ARRAY_TASK_ID / _MIN / _COUNT). A task that
# finds its folder already started — it was preempted, requeued or resubmitted —
# continues it with --resume, which gives the same bytes as an uninterrupted run.
# Join the shards with merge.sbatch (scripts/slurm/submit.sh does both).
# DATASET_GEN: the binary (default: dataset-gen on PATH).
#SBATCH --job-name=bricklay-generate
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --cpus-per-task=1
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: sbatch --array=0-N generate-shard.sbatch SHARDS [generate options...]" >&2; exit 2; }
: "${SLURM_ARRAY_TASK_ID:?run this as a Slurm job array task (sbatch --array=0-N)}"
shards=$1
shift
out=$shards/shard-$SLURM_ARRAY_TASK_ID
resume=()
[ -d "$out" ] && [ -n "$(ls -A "$out")" ] && resume=(--resume)
mkdir -p "$shards"
# The run report goes beside the folder (SHARDS/shard-<ID>.run.json).
exec "${DATASET_GEN:-dataset-gen}" generate "$@" --shard auto --jobs "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$out" "${resume[@]}"
