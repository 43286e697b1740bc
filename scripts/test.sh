#!/usr/bin/env bash
# Sets up the environment and runs the test suite (extra arguments go to pytest).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 SDL_VIDEODRIVER=dummy
.venv/bin/python -m pytest -q --durations=8 "$@"
