#!/usr/bin/env bash
# Seconds per meta-step of the default training config: bricklay's trainer
# (candle, CPU) vs the same first-order MAML step in PyTorch
# (bench/maml_step.py), same machine, same thread count, alternating.
#
#   bench/trainer_compare.sh [--threads N] [--steps S] [--repeats R]
#
# * ours:   trainer bench --threads N --steps S (built by scripts/build.sh, as the
#           tests build it): synthetic data of the default config's exact shapes
#           (7 tasks x (5 + 5 trajectories x 8 frames) of 128 x 72 RGB-D), the
#           training code path (sampling, batching, inner step, meta-gradient, Adam).
# * theirs: bench/maml_step.py --threads N --steps S in the cached Python venv
#           (scripts/python-env.sh; torch CPU), the same network, loss, shapes
#           and step; torch.set_num_threads(N), one inter-op thread. Run twice,
#           with OpenMP's default (spinning) and with OMP_WAIT_POLICY=PASSIVE
#           waiting: spinning wins on idle cores and loses badly on busy ones,
#           so the faster of the two is PyTorch's number.
# Each side runs one untimed warm-up step, then S timed steps, R times
# (defaults: 2 threads, 5 steps, 3 repeats). Printed: the median over all timed
# steps of wall-clock and CPU seconds per meta-step, theirs/ours, peak RSS; a
# JSON summary is the last stdout line.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(cd "$here/.." && pwd)
threads=2
steps=5
repeats=3
while [[ $# -gt 0 ]]; do
    case $1 in
        --threads) threads=$2; shift 2 ;;
        --steps) steps=$2; shift 2 ;;
        --repeats) repeats=$2; shift 2 ;;
        -h|--help) sed -n '2,21p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "trainer_compare.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

tmp=$(mktemp -d "${TMPDIR:-/tmp}/bricklay-trainer-compare.XXXXXX")
trap 'rm -rf "$tmp"' EXIT

py=$("$root/scripts/python-env.sh" | tail -1)
cd "$root"
. scripts/build.sh
export OMP_NUM_THREADS=$threads MKL_NUM_THREADS=$threads OPENBLAS_NUM_THREADS=$threads
for r in $(seq 1 "$repeats"); do
    echo "trainer_compare: repeat $r/$repeats: ours ($threads threads, $steps steps)" >&2
    "$BIN/trainer" bench --threads "$threads" --steps "$steps" --warmup 1 --json >"$tmp/ours-$r.json"
    echo "trainer_compare: repeat $r/$repeats: pytorch ($threads threads, $steps steps)" >&2
    "$py" "$here/maml_step.py" --threads "$threads" --steps "$steps" --warmup 1 >"$tmp/torch-$r.json"
    echo "trainer_compare: repeat $r/$repeats: pytorch, OMP_WAIT_POLICY=PASSIVE" >&2
    OMP_WAIT_POLICY=PASSIVE "$py" "$here/maml_step.py" --threads "$threads" --steps "$steps" --warmup 1 \
        >"$tmp/torchpassive-$r.json"
done

"$py" - "$tmp" "$repeats" <<'PYEOF'
import json, statistics, sys
tmp, repeats = sys.argv[1], int(sys.argv[2])
load = lambda side: [json.loads(open(f"{tmp}/{side}-{r}.json").read().strip().splitlines()[-1]) for r in range(1, repeats + 1)]
def med(rows, key):
    vals = [v for row in rows for v in (row.get(key) or [])]
    return statistics.median(vals) if vals else float("nan")
def summary(rows):
    return {"median_s": med(rows, "seconds_per_step"), "median_cpu_s": med(rows, "cpu_seconds_per_step"),
            "peak_rss_mb": max(x.get("peak_rss_mb") or float("nan") for x in rows), "runs": [x["median_s"] for x in rows]}
ours = summary(load("ours"))
spin, passive = summary(load("torch")), summary(load("torchpassive"))
torch_impl = load("torch")[0]["impl"]
best = min((spin, "spinning"), (passive, "passive"), key=lambda t: t[0]["median_s"])
print(f"{'':30}{'bricklay (candle)':>18}{torch_impl + ', spin':>30}{'passive':>10}")
print(f"{'s/meta-step, wall (median)':30}{ours['median_s']:>18.3f}{spin['median_s']:>30.3f}{passive['median_s']:>10.3f}")
print(f"{'s/meta-step, CPU (median)':30}{ours['median_cpu_s']:>18.3f}{spin['median_cpu_s']:>30.3f}{passive['median_cpu_s']:>10.3f}")
print(f"{'peak RSS (MiB)':30}{ours['peak_rss_mb']:>18.0f}{spin['peak_rss_mb']:>30.0f}{passive['peak_rss_mb']:>10.0f}")
ratio = best[0]["median_s"] / ours["median_s"]
print(f"{load('ours')[0]['threads']} threads; PyTorch's faster setting ({best[1]} OpenMP waiting) / ours: {ratio:.2f}x wall "
      f"(run medians: ours {[round(x, 3) for x in ours['runs']]}, pytorch {[round(x, 3) for x in best[0]['runs']]})")
print(json.dumps({
    "repeats": repeats, "threads": load("ours")[0]["threads"], "ours": ours,
    "pytorch": {"impl": torch_impl, "spinning": spin, "passive": passive, "faster": best[1]},
    "ratio_wall": ratio,
}))
PYEOF
