"""The main job's fresh-clone runs, collected in one results file with each run's own machine, commit and seeds.

Each `main_job.json` that `bash scripts/main.sh` writes (`OUT`/main_job.json) is added as one run, keeping what it
recorded itself (machine, commit, date, stage times, recipe, result); a run already in the file (same commit, date
and seeds) is not added twice. Writes `main_job_runs.{json,md}`; README.md renders the range from it.

    git clone <repo> /tmp/fresh && cd /tmp/fresh && SEED=1001 TEACHER_SEED=1000 bash scripts/main.sh
    .venv/bin/python benchmarks/main_job_runs.py --add /tmp/fresh/outputs/pusht_end_to_end/main_job.json
"""

import argparse
import json
from pathlib import Path

from lerobot_contrastive_harness.benchmarking.render import main_job_runs
from lerobot_contrastive_harness.benchmarking.results import write_results

OUT = Path(__file__).resolve().parent / "results"


def run_key(run: dict) -> tuple:
    return run["commit"], run["date"], run.get("recipe", {}).get("seed"), run.get("recipe", {}).get("teacher_seed")


def read_run(path: Path) -> dict:
    """One main_job.json; a ValueError naming `path` if it is not one."""
    try:
        run = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable main_job.json ({e})") from e
    if not isinstance(run, dict) or "result" not in run or "wall_s" not in run:
        raise ValueError(f"{path}: not a main_job.json (no result / wall_s)")
    return run


def collect(existing: list[dict], added: list[dict]) -> list[dict]:
    """`existing` runs, then each of `added` not in them yet, in date order."""
    runs = {run_key(r): r for r in existing}
    for run in added:
        runs.setdefault(run_key(run), run)
    return sorted(runs.values(), key=lambda r: r["date"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--add", nargs="+", type=Path, required=True, help="main_job.json files of finished runs")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--note", default=None, help="how the runs were made (kept from the file when omitted)")
    args = parser.parse_args()
    previous = json.loads(path.read_text()) if (path := args.out / "main_job_runs.json").exists() else {}
    try:
        runs = collect(previous.get("runs", []), [read_run(p) for p in args.add])
    except ValueError as e:
        parser.error(str(e))
    payload = {"runs": runs}
    note = previous.get("note", "") if args.note is None else args.note
    write_results(args.out, "main_job_runs", payload, "The main job on fresh clones", main_job_runs(payload), note)
    print(main_job_runs(payload))


if __name__ == "__main__":
    main()
