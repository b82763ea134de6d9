#!/usr/bin/env bash
# The results behind the README, rerun and compared.
#
#   scripts/results.sh run   NAME [WORK]   run docs/results/NAME/experiment.sh in WORK
#                                          (default runs/results/NAME) and copy its result
#                                          files into docs/results/NAME/
#   scripts/results.sh check NAME [WORK]   run it again in a fresh WORK and compare with the
#                                          committed files; exit 1 and list every difference
#
# An experiment is a bash file that uses $BIN/dataset-gen, $BIN/trainer and writes
# under $WORK (it is run from the repository root). Its result files are every
# eval.json, aggregate.json, aggregate.md, metrics.csv and lineage.json (a relabelled
# dataset's rounds) under WORK, kept with their
# paths relative to WORK; each eval.json is committed gzipped (eval.json.gz, `gzip -n`,
# a fifteenth of its size; read it with zcat). They are compared byte for byte (an
# eval.json by its uncompressed content), except the wall-clock column of
# metrics.csv (seconds_per_meta_step), which is left out of the comparison.
# Training and evaluation are pure functions of (dataset, config, seed), so a
# difference means the build changed a result.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

usage() { sed -n '2,9p' "$0" >&2; exit 2; }
[ $# -ge 2 ] || usage
action=$1 name=$2
case "$action" in run | check) ;; *) echo "error: $action: not an action (allowed: run, check)" >&2; exit 2 ;; esac
# NAME is one folder of docs/results: no path, so nothing outside the repository runs.
if ! [[ $name =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ ]]; then
    echo "error: $name: not an experiment name (allowed: a folder name under docs/results, letters, digits, . _ -)" >&2
    exit 2
fi
experiment="docs/results/$name/experiment.sh"
[ -f "$experiment" ] || { echo "error: $experiment: no such experiment" >&2; exit 2; }
work=${3:-runs/results/$name}

# BRICKLAY_BIN: a folder holding dataset-gen and trainer to use instead of building
# (e.g. a copy kept fixed while the source changes during a long queue of runs).
if [ -n "${BRICKLAY_BIN:-}" ]; then BIN=$BRICKLAY_BIN; else . scripts/build.sh; fi

result_files() { # the result files under $1, relative to it, sorted (eval.json as committed: .gz too)
    (cd "$1" && find . -type f \( -name eval.json -o -name eval.json.gz -o -name aggregate.json \
        -o -name aggregate.md -o -name metrics.csv -o -name lineage.json \) -not -path './dataset/*' | sed 's|^\./||' | LC_ALL=C sort)
}

without_times() { # metrics.csv without its wall-clock column
    cut -d, -f1-5,7- "$1"
}

run_experiment() {
    mkdir -p "$1"
    WORK=$1 BIN=$BIN bash "$experiment"
}

case "$action" in
run)
    run_experiment "$work"
    dest="docs/results/$name"
    result_files "$work" | while read -r f; do
        mkdir -p "$dest/$(dirname "$f")"
        case "$f" in
        *eval.json) gzip -n -9 -c "$work/$f" >"$dest/$f.gz" ;;
        *) cp "$work/$f" "$dest/$f" ;;
        esac
    done
    echo "results of $name in $dest ($(result_files "$work" | wc -l) files)"
    ;;
check)
    if [ -e "$work" ]; then
        echo "error: $work exists; remove it or pass another WORK folder for a fresh run" >&2
        exit 2
    fi
    run_experiment "$work"
    committed="docs/results/$name"
    status=0
    while read -r c; do
        f=${c%.gz}
        if [ ! -f "$work/$f" ]; then
            echo "missing: $f (committed, not produced)"
            status=1
        elif [[ $f == */metrics.csv || $f == metrics.csv ]]; then
            cmp -s <(without_times "$committed/$f") <(without_times "$work/$f") || { echo "differs: $f"; status=1; }
        elif [[ $c == *.gz ]]; then
            cmp -s <(gzip -dc "$committed/$c") "$work/$f" || { echo "differs: $f"; status=1; }
        else
            cmp -s "$committed/$f" "$work/$f" || { echo "differs: $f"; status=1; }
        fi
    done < <(result_files "$committed")
    [ $status -eq 0 ] && echo "$name: every committed result reproduced ($(result_files "$committed" | wc -l) files)"
    exit $status
    ;;
*) usage ;;
esac
