#!/usr/bin/env bash
# Throughput of bricklay's generator vs an equivalent PyBullet 3.2.7 + Python
# pipeline (bench/pybullet_pipeline.py), same machine, same run, one core each.
#
#   bench/compare.sh [--tasks N] [--repeats R] [--keep]
#
# * ours:   dataset-gen generate (built by scripts/build.sh, as the tests build it)
#           --config bench/bench.toml (tasks = N, 15 trials each) --jobs 1;
#           its run report (<out>.run.json) gives episodes_per_second.
# * theirs: bench/pybullet_pipeline.py on the same number of episodes and the
#           same wall designs (read from our dataset's meta/tasks.parquet),
#           single process, BLAS/OpenMP pinned to one thread.
# The two alternate R times (default 3); medians and ours/theirs are printed,
# and a JSON summary is the last stdout line. Both sides time themselves
# (process start-up, cargo and interpreter start excluded on both sides).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(cd "$here/.." && pwd)
tasks=2
repeats=3
keep=0
while [[ $# -gt 0 ]]; do
    case $1 in
        --tasks) tasks=$2; shift 2 ;;
        --repeats) repeats=$2; shift 2 ;;
        --keep) keep=1; shift ;;
        -h|--help) sed -n '2,16p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "compare.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

tmp=$(mktemp -d "${TMPDIR:-/tmp}/bricklay-compare.XXXXXX")
if [[ $keep -eq 0 ]]; then trap 'rm -rf "$tmp"' EXIT; else echo "compare: keeping $tmp" >&2; fi

t0=$(date +%s.%N)
py=$("$here/python-env.sh" | tail -1)
t1=$(date +%s.%N)
setup_s=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }')
echo "compare: python env ready in ${setup_s} s ($py)" >&2

sed -e "s/^tasks = .*/tasks = $tasks/" "$here/bench.toml" >"$tmp/config.toml"
episodes=$((tasks * 15))
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1

cd "$root"
. scripts/build.sh
for r in $(seq 1 "$repeats"); do
    echo "compare: repeat $r/$repeats: ours ($episodes episodes)" >&2
    rm -rf "$tmp/ours-$r" "$tmp/ours-$r.run.json"
    "$BIN/dataset-gen" generate \
        --config "$tmp/config.toml" --out "$tmp/ours-$r" --jobs 1 >&2
    [[ -f $tmp/ours-$r.run.json ]] || { echo "compare: no run report $tmp/ours-$r.run.json" >&2; exit 1; }
    [[ -f $tmp/designs.parquet ]] || cp "$tmp/ours-$r/meta/tasks.parquet" "$tmp/designs.parquet"
    echo "compare: repeat $r/$repeats: pybullet ($episodes episodes)" >&2
    rm -rf "$tmp/pb-$r"
    "$py" "$here/pybullet_pipeline.py" --episodes "$episodes" --out "$tmp/pb-$r" \
        --designs "$tmp/designs.parquet" >"$tmp/pb-$r.json"
    rm -rf "$tmp/ours-$r" "$tmp/pb-$r"  # keep the reports only
done

"$py" - "$tmp" "$repeats" "$setup_s" <<'PYEOF'
import json, statistics, sys
tmp, repeats, setup = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
ours = [json.load(open(f"{tmp}/ours-{r}.run.json")) for r in range(1, repeats + 1)]
pb = [json.load(open(f"{tmp}/pb-{r}.json")) for r in range(1, repeats + 1)]
med = lambda rows, k: statistics.median(x[k] for x in rows)
o_eps, p_eps = med(ours, "episodes_per_second"), med(pb, "episodes_per_second")
o_fps, p_fps = med(ours, "frames_per_second"), med(pb, "frames_per_second")
stages = {k: statistics.median(x["stage_seconds"].get(k, 0.0) for x in pb) for k in pb[0]["stage_seconds"]}
print(f"{'':22}{'bricklay (rust)':>18}{'pybullet 3.2.7':>18}")
print(f"{'episodes (per run)':22}{med(ours, 'episodes'):>18.0f}{med(pb, 'episodes'):>18.0f}")
print(f"{'failed trials':22}{med(ours, 'failures'):>18.0f}{med(pb, 'failures'):>18.0f}")
print(f"{'frames (per run)':22}{med(ours, 'frames'):>18.0f}{med(pb, 'frames'):>18.0f}")
print(f"{'seconds (median)':22}{med(ours, 'seconds'):>18.3f}{med(pb, 'seconds'):>18.3f}")
print(f"{'episodes/s (median)':22}{o_eps:>18.2f}{p_eps:>18.2f}")
print(f"{'trials/s (median)':22}{med(ours, 'episodes_per_second') if not med(ours, 'failures') else float('nan'):>18.2f}{med(pb, 'trials_per_second'):>18.2f}")
print(f"{'frames/s (median)':22}{o_fps:>18.1f}{p_fps:>18.1f}")
print(f"ratio ours/theirs: {o_eps / p_eps:.1f}x episodes/s, {o_fps / p_fps:.1f}x frames/s "
      f"(runs: ours {[round(x['episodes_per_second'], 2) for x in ours]}, "
      f"pybullet {[round(x['episodes_per_second'], 2) for x in pb]})")
print("pybullet stage seconds (median): " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
print(json.dumps({
    "repeats": repeats, "python_env_setup_seconds": setup,
    "ours": {"episodes_per_second": o_eps, "frames_per_second": o_fps, "runs": [x["episodes_per_second"] for x in ours]},
    "pybullet": {"episodes_per_second": p_eps, "frames_per_second": p_fps, "runs": [x["episodes_per_second"] for x in pb],
                 "trials_per_second": med(pb, "trials_per_second"),
                 "failures": [x["failures"] for x in pb], "failures_by_reason": pb[0]["failures_by_reason"],
                 "stage_seconds": stages},
    "ratio_episodes_per_second": o_eps / p_eps, "ratio_frames_per_second": o_fps / p_fps,
}))
PYEOF
