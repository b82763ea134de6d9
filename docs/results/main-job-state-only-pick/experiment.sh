# The main job as it is now (scripts/pipeline.sh with configs/quick-train.toml,
# which hides the design and the image from the pick: policy.pick_inputs =
# "state-only", chosen on the validation walls in pick-inputs/): the commands
# of main-job-3-seeds/experiment.sh with this config, seeds 0, 1 and 2 unless
# SEEDS says otherwise (seed-0/ holds what `./scripts/pipeline.sh` writes).
# Run by scripts/results.sh (it sets BIN and WORK); about 8 min per seed on 2 cores.
set -euo pipefail
CONFIG=configs/quick-train.toml SEEDS=${SEEDS:-0 1 2} bash docs/results/main-job-3-seeds/experiment.sh
