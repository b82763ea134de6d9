#!/usr/bin/env bash
# Environment step throughput: bricklay's Gymnasium environment (python/) vs the
# same step on PyBullet 3.2.7 (bench/env_step.py: collision-checked edge,
# 128 x 72 RGB-D render, TCP pose), one process on one core each (taskset -c 0),
# alternating R times (default 3); medians and ours/peer. Then ours with 2
# environments on 2 cores against 1: each stepped by its own thread (step
# releases the GIL), in Gymnasium's SyncVectorEnv and AsyncVectorEnv, and in
# bricklay's BricklayVectorEnv (one call steps both in parallel).
#
#   bench/env_compare.sh [--steps N] [--repeats R]
#
# The last stdout line is a JSON summary.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(cd "$here/.." && pwd)
steps=2000
repeats=3
while [[ $# -gt 0 ]]; do
    case $1 in
        --steps) steps=$2; shift 2 ;;
        --repeats) repeats=$2; shift 2 ;;
        -h|--help) sed -n '2,11p' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) echo "env_compare.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-${BRICKLAY_CACHE:-$HOME/.cache/bricklay}/target}"
ours_py=$("$root/scripts/python-env.sh" | tail -1)
peer_py=$("$here/python-env.sh" | tail -1)
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for r in $(seq "$repeats"); do
    taskset -c 0 "$ours_py" "$here/env_step.py" ours --steps "$steps" >>"$tmp/ours.jsonl"
    taskset -c 0 "$peer_py" "$here/env_step.py" peer --steps "$steps" >>"$tmp/peer.jsonl"
    echo "env_compare: repeat $r: ours $(tail -1 "$tmp/ours.jsonl" | cut -c1-120)" >&2
    echo "env_compare: repeat $r: peer $(tail -1 "$tmp/peer.jsonl" | cut -c1-120)" >&2
done
for r in $(seq "$repeats"); do
    taskset -c 0,1 "$ours_py" "$here/env_step.py" ours --steps "$steps" --vector 2 >>"$tmp/vector.jsonl"
    echo "env_compare: repeat $r: vector $(tail -1 "$tmp/vector.jsonl")" >&2
done
"$ours_py" - "$tmp" "$steps" <<'PY'
import json, statistics, sys
tmp, steps = sys.argv[1], int(sys.argv[2])
load = lambda n: [json.loads(l) for l in open(f"{tmp}/{n}.jsonl")]
ours, peer, vec = load("ours"), load("peer"), load("vector")
med = lambda xs: statistics.median(xs)
o = med([x["steps_per_second"] for x in ours])
p = med([x["steps_per_second"] for x in peer])
one = med([x["steps_per_second"] for x in vec])
thr = med([x["threads"]["steps_per_second"] for x in vec])
asy = med([x["async"]["steps_per_second"] for x in vec])
syn = med([x["sync"]["steps_per_second"] for x in vec])
bat = med([x["batched"]["steps_per_second"] for x in vec])
bat1 = med([x["batched1"]["steps_per_second"] for x in vec])
print(f"one core, 128 x 72: ours {o:.0f} steps/s, PyBullet {p:.0f} steps/s: ours/peer {o / p:.1f}x (medians of {len(ours)})")
print(f"2 envs on 2 cores: own threads {thr:.0f} steps/s ({thr / one:.2f}x of 1), "
      f"SyncVectorEnv {syn:.0f} ({syn / one:.2f}x), AsyncVectorEnv {asy:.0f} ({asy / one:.2f}x), "
      f"BricklayVectorEnv {bat:.0f} ({bat / one:.2f}x; of 1: {bat1:.0f}, {bat / bat1:.2f}x)")
print(json.dumps({"steps": steps, "repeats": len(ours), "ours_steps_per_s": o, "peer_steps_per_s": p, "ratio": o / p,
                  "single_on_2_cores": one, "threads2_steps_per_s": thr, "async2_steps_per_s": asy, "sync2_steps_per_s": syn, "sync_scaling": syn / one,
                  "threads_scaling": thr / one, "async_scaling": asy / one,
                  "batched2_steps_per_s": bat, "batched1_steps_per_s": bat1, "batched_scaling": bat / one,
                  "batched_scaling_of_batched1": bat / bat1}))
PY
