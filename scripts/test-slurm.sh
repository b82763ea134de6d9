#!/usr/bin/env bash
# Sharded generation on a real Slurm: a one-node cluster on this machine.
#
# Installs Debian's slurm-wlm and munge where missing (once; later runs find them),
# starts munged, slurmctld and slurmd with their own config, keys, ports and state
# under a temporary folder, and
#   1. submits scripts/slurm/submit.sh: an array of 4 shards of the tiny preset and
#      the dependent merge; the merged dataset's SHA256SUMS must equal a single
#      unsharded `generate`'s;
#   2. submits an array of 4 shards of the tiny preset with 40 tasks (so that a
#      shard runs long enough to be stopped half-way), kills one shard mid-run
#      (scancel --signal=KILL: the job ends with its folder half written), requeues
#      it (scontrol requeue: the same array task, which resumes its folder) and
#      merges: the same SHA256SUMS as a single run of that config.
# The daemons it started are stopped by their PIDs on every exit path. Where Slurm
# cannot be installed or started here it says so and exits 0 (a skip), unless
# BRICKLAY_REQUIRE_SLURM=1.
#
#   scripts/test-slurm.sh            # uses scripts/build.sh's binaries
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

skip() {
    echo "SKIP test-slurm: $*" >&2
    [ "${BRICKLAY_REQUIRE_SLURM:-0}" = 1 ] && exit 1
    exit 0
}
fail() { echo "FAIL test-slurm: $*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || skip "slurmd must run as root to start jobs, and this is uid $(id -u)"
missing=()
for c in munged slurmctld slurmd sbatch squeue scontrol scancel; do command -v "$c" >/dev/null || missing+=("$c"); done
if [ ${#missing[@]} -gt 0 ]; then
    echo "== installing slurm-wlm and munge (missing: ${missing[*]})" >&2
    . scripts/apt-install.sh
    apt_install slurm-wlm munge || skip "apt-get could not install slurm-wlm and munge"
fi

if [ -n "${BRICKLAY_BIN:-}" ]; then BIN=$BRICKLAY_BIN; else . scripts/build.sh; fi
export DATASET_GEN=$BIN/dataset-gen

work=$(mktemp -d)
pids=()
cleanup() {
    local p
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    for p in "${pids[@]}"; do
        for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
        kill -9 "$p" 2>/dev/null || true
    done
    # Jobs still running are children of slurmd's slurmstepd; they end with it.
    rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

logs() { # the daemons' logs, for a failure's context
    local f
    for f in "$work"/log/*.log; do echo "--- $f" >&2; tail -20 "$f" >&2; done
}

mkdir -p "$work"/{munge,state,spool,log}
chmod 700 "$work/munge"
dd if=/dev/urandom of="$work/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$work/munge/munge.key"
munged -F -f --key-file="$work/munge/munge.key" --socket="$work/munge/munge.socket" \
    --pid-file="$work/munge/munged.pid" --log-file="$work/log/munged.log" \
    --seed-file="$work/munge/munged.seed" 2>>"$work/log/munged.log" &
pids+=($!)
for _ in $(seq 50); do [ -S "$work/munge/munge.socket" ] && break; sleep 0.1; done
[ -S "$work/munge/munge.socket" ] || { logs; skip "munged did not start"; }

host=$(hostname -s)
port=$((20000 + RANDOM % 20000))
cpus=$(nproc)
cat >"$work/slurm.conf" <<EOF
ClusterName=bricklay-test
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
SlurmctldPort=$port
SlurmdPort=$((port + 1))
AuthType=auth/munge
CredType=cred/munge
# cred_expire: a requeued job waits cred_expire + 1 s before it starts again (default 120).
AuthInfo=socket=$work/munge/munge.socket,cred_expire=10
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/builtin
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
MinJobAge=600
NodeName=bricklay-node NodeHostname=$host NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$work/slurm.conf
slurmctld -D -f "$SLURM_CONF" >>"$work/log/slurmctld.out" 2>&1 &
pids+=($!)
slurmd -D -f "$SLURM_CONF" -N bricklay-node >>"$work/log/slurmd.out" 2>&1 &
pids+=($!)
up=0
for _ in $(seq 100); do
    if sinfo -h -N -o '%T' 2>/dev/null | grep -qx 'idle'; then up=1; break; fi
    sleep 0.2
done
[ $up = 1 ] || { logs; cat "$work"/log/*.out >&2 || true; skip "slurmctld/slurmd did not bring the node up"; }
echo "== Slurm $(sinfo -V | cut -d' ' -f2) up: one node, $cpus CPUs (ports $port, $((port + 1)))" >&2

# Waits (up to $2 s, default 300) until none of the jobs in $1 (comma-separated) is
# pending or running.
wait_jobs() {
    local deadline=$((SECONDS + ${2:-300}))
    while [ -n "$(squeue -h -j "$1" -o %i 2>/dev/null)" ]; do
        [ $SECONDS -lt $deadline ] || { squeue >&2; logs; fail "jobs $1 still queued after ${2:-300} s"; }
        sleep 0.5
    done
}
state() { scontrol show job "$1" -o | grep -o 'JobState=[A-Z_]*' | head -1 | cut -d= -f2; }

"$BIN/dataset-gen" generate --preset tiny --out "$work/single" --jobs 1 >&2

echo "== 1. array of 4 shards and the dependent merge" >&2
read -r array merge < <(scripts/slurm/submit.sh 4 "$work/shards" "$work/merged" --preset tiny)
wait_jobs "$array,$merge"
for k in 0 1 2 3; do
    [ "$(state "${array}_$k")" = COMPLETED ] || { cat "$work"/shards/logs/* >&2; fail "shard $k: $(state "${array}_$k")"; }
done
[ "$(state "$merge")" = COMPLETED ] || { cat "$work"/shards/logs/* >&2; fail "merge: $(state "$merge")"; }
cmp "$work/single/SHA256SUMS" "$work/merged/SHA256SUMS" || fail "the merged dataset differs from a single run's"
echo "ok: 4 shards + merge through sbatch = one generate ($(wc -l <"$work/single/SHA256SUMS") files)" >&2

echo "== 2. one shard killed mid-run and requeued" >&2
"$BIN/dataset-gen" generate --preset tiny --print-config | sed 's/^tasks = 10$/tasks = 40/' >"$work/tiny40.toml"
grep -qx 'tasks = 40' "$work/tiny40.toml" || fail "the tiny preset no longer has tasks = 10"
"$BIN/dataset-gen" generate --config "$work/tiny40.toml" --out "$work/single40" --jobs 1 >&2
s2=$work/shards-requeue
mkdir -p "$s2/logs"
array=$(sbatch --parsable --array=0-3 --output="$s2/logs/%x-%A_%a.out" scripts/slurm/generate-shard.sbatch "$s2" \
    --config "$work/tiny40.toml")
array=${array%%;*}
deadline=$((SECONDS + 120))
until [ -s "$s2/shard-1/.journal.jsonl" ]; do # shard 1 has recorded work
    [ ! -f "$s2/shard-1/SHA256SUMS" ] || fail "shard 1 finished before it could be killed"
    [ $SECONDS -lt $deadline ] || fail "shard 1 did not start"
    sleep 0.02
done
scancel --signal=KILL --full "${array}_1"
wait_jobs "$array"
[ ! -f "$s2/shard-1/SHA256SUMS" ] || fail "shard 1 finished although it was killed"
killed=$(state "${array}_1")
kept=$(wc -l <"$s2/shard-1/.journal.jsonl")
echo "shard 1 killed mid-run: $killed, $kept journal lines kept" >&2
scontrol requeue "${array}_1"
wait_jobs "$array"
[ "$(state "${array}_1")" = COMPLETED ] || { cat "$s2"/logs/* >&2; fail "requeued shard 1: $(state "${array}_1")"; }
merge=$(sbatch --parsable --output="$s2/logs/%x-%j.out" scripts/slurm/merge.sbatch "$s2" "$work/merged-requeue")
merge=${merge%%;*}
wait_jobs "$merge"
[ "$(state "$merge")" = COMPLETED ] || { cat "$s2"/logs/* >&2; fail "merge after the requeue: $(state "$merge")"; }
cmp "$work/single40/SHA256SUMS" "$work/merged-requeue/SHA256SUMS" ||
    fail "after a killed and requeued shard the merged dataset differs from a single run's"
echo "ok: a shard killed with SIGKILL ($killed, $kept journal lines kept) and requeued resumes to the same bytes" >&2
