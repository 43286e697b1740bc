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
# the research harness (grid runner, reports, charts): tests and benchmarks import it
.venv/bin/pip install -e ./harness --no-deps
# torchcodec, LeRobot's default video decoder, loads FFmpeg's shared libraries (versions 4-8); without them every
# LeRobot console script starts with a ~40-line loading report. Install them where we can (root with apt).
if ! .venv/bin/python -c "import torchcodec" >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null
  else
    echo "setup: install FFmpeg 4-8 (e.g. 'sudo apt-get install ffmpeg') so LeRobot scripts start without torchcodec's loading report" >&2
  fi
fi
