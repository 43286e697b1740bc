#!/usr/bin/env bash
# Sets up the environment and runs the test suite (extra arguments go to pytest).
# Two pytest-xdist workers with one thread each (and one in every console script they start), a test module at a
# time per worker, the longest end-to-end runs first (tests/conftest.py's START_FIRST).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 SDL_VIDEODRIVER=dummy OMP_NUM_THREADS=1
.venv/bin/python -m pytest -q --durations=8 -n 2 --dist loadscope --no-loadscope-reorder "$@"
