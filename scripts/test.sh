#!/usr/bin/env bash
# Sets up the virtual environment (inside the clone, rebuilt from scratch when absent) and runs the tests.
# pip's cache (~/.cache/pip) is kept, so only the first install downloads torch (~4 GB).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3.12}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  .venv/bin/pip install --upgrade pip
fi
.venv/bin/pip install -e ".[test]"
export MUJOCO_GL=egl SDL_VIDEODRIVER=dummy HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1
.venv/bin/python -m pytest -q "$@"
