#!/usr/bin/env bash
# Sets up the environment and runs the main job: import the real Push-T demos, annotate them by consensus,
# train a short CPU run (teacher, then one-step distillation), evaluate in gym-pusht and print the result.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PATH="$PWD/.venv/bin:$PATH"
bash examples/pusht_end_to_end.sh "$@"
