#!/usr/bin/env bash
# Set up (once) and locate the cached Python venv of the PyBullet peer pipeline:
# scripts/python-env.sh with bench/requirements.txt. pybullet 3.2.7 has wheels
# up to CPython 3.12 on some platforms only, so 3.11 is preferred; where no
# wheel exists its sdist is built once (needs a C++ compiler) and cached.
#
#   PY=$(bench/python-env.sh | tail -1)
#   "$PY" bench/pybullet_pipeline.py --episodes 30 --out /tmp/pb
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
BRICKLAY_PY_REQUIREMENTS="$here/requirements.txt" \
BRICKLAY_PY_VERSIONS="3.11 3.12 3.10" \
BRICKLAY_PY_NAME="bench-venv" \
BRICKLAY_PY_SMOKE="import pybullet, numpy, pyarrow, PIL" \
BRICKLAY_PY_FFMPEG=0 \
BRICKLAY_PY_SDIST=1 \
    exec "$here/../scripts/python-env.sh"
