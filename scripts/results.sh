#!/usr/bin/env bash
# The results behind the README, rerun and compared (scripts/results.py says how).
#
#   scripts/results.sh run   NAME [WORK]   run docs/results/NAME/experiment.sh in WORK
#                                          (default runs/results/NAME) and copy its result
#                                          files into docs/results/NAME/
#   scripts/results.sh check NAME [WORK]   run it again in a fresh WORK and compare with the
#                                          committed files; exit 1 and list every difference
#
# BRICKLAY_BIN: a folder holding dataset-gen and trainer to use instead of building
# (e.g. a copy kept fixed while the source changes during a long queue of runs).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if [ -n "${BRICKLAY_BIN:-}" ]; then BIN=$BRICKLAY_BIN; else . scripts/build.sh; fi
BIN=$BIN exec python3 scripts/results.py "$@"
