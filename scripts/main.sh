#!/usr/bin/env bash
# Sets up the environment and runs the main job: import the real Push-T demos, annotate them by consensus,
# train a short CPU run (teacher, then one-step distillation), evaluate in gym-pusht and print the result.
# The stage timings and the result land in outputs/pusht_end_to_end/main_job.json (OUT=... moves it).
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS
bash scripts/setup.sh
export PATH="$PWD/.venv/bin:$PATH"
SETUP_S=$((SECONDS - start)) bash examples/pusht_end_to_end.sh "$@"
