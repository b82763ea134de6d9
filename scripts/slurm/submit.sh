#!/usr/bin/env bash
# Submit a sharded generation to Slurm: an array of N shards, then the merge,
# which starts only when every shard succeeded (--dependency=afterok).
#
#   scripts/slurm/submit.sh N SHARDS OUT [generate options...]
#   scripts/slurm/submit.sh 16 /scratch/paper-shards /scratch/paper --preset paper
#
# Prints the array's and the merge's job IDs. Extra sbatch options (partition,
# account, time limit) go in SBATCH_* variables, e.g. SBATCH_PARTITION=cpu.
# Logs: SHARDS/logs/. DATASET_GEN: the binary (default: dataset-gen on PATH).
set -euo pipefail
[ $# -ge 3 ] || { sed -n '2,10p' "$0" >&2; exit 2; }
n=$1 shards=$2 out=$3
shift 3
[[ $n =~ ^[1-9][0-9]*$ ]] || { echo "error: N = '$n': the number of shards must be a whole number ≥ 1" >&2; exit 2; }
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
mkdir -p "$shards/logs"
array=$(sbatch --parsable --array="0-$((n - 1))" --output="$shards/logs/%x-%A_%a.out" \
    "$here/generate-shard.sbatch" "$shards" "$@")
array=${array%%;*}
merge=$(sbatch --parsable --dependency="afterok:$array" --output="$shards/logs/%x-%j.out" \
    "$here/merge.sbatch" "$shards" "$out")
echo "${array} ${merge%%;*}"
