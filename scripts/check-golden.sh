#!/usr/bin/env bash
# Outputs that a refactoring must not change, against the hashes committed in
# tests/golden/tiny-seed0.sha256: the end-to-end test (tests/end_to_end.rs, also
# run by `cargo test --release --workspace`), which generates the tiny preset,
# trains it on one thread and on two, evaluates it and compares the hashes.
#
#   scripts/check-golden.sh            # compare; fail and name every file that differs
#   scripts/check-golden.sh --update   # write the hashes of this build (after a change
#                                      # that is meant to change results: say so in its commit)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if [ "${1:-}" = --update ]; then
    export BRICKLAY_UPDATE_GOLDEN=1
fi
exec cargo test --release -p bricklay --test end_to_end -q
