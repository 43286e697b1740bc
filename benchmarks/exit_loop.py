"""Runs the two-process `accelerate launch` test in a loop, with the rest of the suite beside it, and counts hangs.

    .venv/bin/python benchmarks/exit_loop.py [--runs 30] [--no-load | --suite_clone DIR]

Each run is `pytest tests/test_multiprocess.py` (both training stages under `accelerate launch --num_processes=2`,
gloo on CPU); a rank that hangs at exit makes the test fail with "hung past" at its timeout. Meanwhile the rest of
the suite (`scripts/test.sh`'s pytest, two workers, test_multiprocess deselected) runs over and over, so the loop
sees the load under which the hang showed; each of those suite runs that finishes is recorded too (pytest's
counts). With `--suite_clone DIR` the load is the project's test command itself, `bash scripts/test.sh` (what
CI runs), in the clean clone DIR, and the loop waits for the last one to finish. Every finished run is written to `benchmarks/results/exit_loop.json` at once: a stopped loop resumes
where it stopped (`partial` until all runs are in). Exits 1 if any run hung or failed.
"""

import argparse
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lerobot_contrastive_harness.experiments.results import write_json  # noqa: E402
from lerobot_contrastive_harness.run_info import git_commit, machine_info  # noqa: E402

TEST = "tests/test_multiprocess.py"
ENV = {"HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "SDL_VIDEODRIVER": "dummy", "OMP_NUM_THREADS": "1"}
PYTEST = [str(REPO / ".venv/bin/python"), "-m", "pytest", "-q", "-p", "no:cacheprovider"]
LOAD = [*PYTEST, "-n", "2", "--dist", "loadscope", "--no-loadscope-reorder", "--deselect", TEST]


def outcome(code: int, output: str) -> str:
    """passed | hung (the harness killed a script at its timeout) | failed."""
    if code == 0:
        return "passed"
    return "hung" if re.search(r"hung past \d+ s", output) else "failed"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--no-load", action="store_true", help="the loop alone, without the suite beside it")
    parser.add_argument("--suite_clone", type=Path, help="run `bash scripts/test.sh` in this clean clone as the load")
    parser.add_argument("--output", type=Path, default=REPO / "benchmarks" / "results" / "exit_loop.json")
    args = parser.parse_args(argv)
    env = os.environ | ENV
    before = json.loads(args.output.read_text()) if args.output.exists() else {}
    done, suites = before.get("runs", []), before.get("suite_runs", [])
    load, load_log = None, REPO / "outputs" / "exit_loop_suite.log"
    load_log.parent.mkdir(parents=True, exist_ok=True)
    try:
        for i in tqdm(range(len(done), args.runs), desc="exit loop", initial=len(done), total=args.runs):
            if load is not None and load.poll() is not None:
                suites.append(suite_outcome(load.returncode, load_log.read_text(), args.suite_clone or REPO))
            if not args.no_load and (load is None or load.poll() is not None):
                command, where = (["bash", "scripts/test.sh"], args.suite_clone) if args.suite_clone else (LOAD, REPO)
                load = subprocess.Popen(command, cwd=where, env=env, stdout=load_log.open("w"), stderr=subprocess.STDOUT,
                                        start_new_session=True)  # its own group: stopped with every descendant
            start = time.perf_counter()
            proc = subprocess.run([*PYTEST, TEST], cwd=REPO, env=env, capture_output=True, text=True)
            run = {"run": i, "outcome": outcome(proc.returncode, proc.stdout + proc.stderr),
                   "s": round(time.perf_counter() - start, 1), "load_average": round(os.getloadavg()[0], 2),
                   "suite_beside": load is not None and load.poll() is None}  # fmt: skip
            if run["outcome"] != "passed":
                run["output_tail"] = (proc.stdout + proc.stderr)[-3000:]
            done.append(run)
            write(args, done, suites)
        if args.suite_clone and load is not None:  # the clean clone's suite is a result of its own: let it finish
            load.wait()
            suites.append(suite_outcome(load.returncode, load_log.read_text(), args.suite_clone))
            write(args, done, suites)
    finally:
        if load is not None and load.poll() is None:
            os.killpg(load.pid, signal.SIGKILL)
    bad = [r for r in done if r["outcome"] != "passed"]
    print(f"exit loop: {len(done)} runs, {len(bad)} not passed ({[r['outcome'] for r in bad]})", file=sys.stderr)
    return 1 if bad else 0


def suite_outcome(code: int, output: str, where: Path) -> dict:
    """The exit code and pytest's last summary line of one suite run beside the loop, and where it ran."""
    lines = [line.strip("= ") for line in output.splitlines() if re.search(r"\d+ (passed|failed)", line)]
    failed = [line.split()[1] for line in output.splitlines() if line.startswith(("FAILED ", "ERROR "))]
    return {"exit_code": code, "summary": lines[-1] if lines else None, "failed_tests": failed, "where": str(where)}


def write(args, runs: list[dict], suites: list[dict]) -> None:
    info = machine_info()
    counts = {kind: sum(r["outcome"] == kind for r in runs) for kind in ("passed", "hung", "failed")}
    write_json(args.output, {
        "command": f"{info['command']}", "commit": git_commit(), "machine": info["machine"], "date": info["date"],
        "partial": len(runs) < args.runs, "runs_planned": args.runs, **counts,
        "suite_beside": None if args.no_load else shlex.join(["bash", "scripts/test.sh"]) if args.suite_clone
        else shlex.join(LOAD), "suite_runs": suites,
        "median_s": sorted(r["s"] for r in runs)[len(runs) // 2], "runs": runs,
    })  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
