#!/usr/bin/env bash
# Creates the virtual environment inside the clone (when absent) and installs the project into it.
# pip's cache (~/.cache/pip) is kept, so only the first install downloads torch (~4 GB).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3.12}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  .venv/bin/pip install --upgrade pip
fi
.venv/bin/pip install -e ".[test]"
