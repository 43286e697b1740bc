"""Times the project's test command and records its outcome in `benchmarks/results/test_suite.json`.

    .venv/bin/python benchmarks/test_suite.py [pytest arguments, e.g. -k hub]

Runs `bash scripts/test.sh` (setup, then the whole suite; extra arguments go to pytest), shows its output as it
comes, and writes the wall time, pytest's counts, the slowest tests (`--durations`) and the load average before
the run (above 1 on this 2-core machine: others were using it, the note says so). Exits with the suite's status.
"""

import argparse
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from lerobot_contrastive_harness.experiments.results import write_json  # noqa: E402
from lerobot_contrastive_harness.run_info import git_commit, machine_info  # noqa: E402

COMMAND = ["bash", "scripts/test.sh"]
# pytest -q's last line, e.g. "280 passed, 3 skipped, 1 warning in 421.07s (0:07:01)".
_COUNT = re.compile(r"(\d+) (passed|failed|skipped|errors?|xfailed|xpassed|deselected)\b")
# A --durations line, e.g. "95.21s call     tests/test_examples.py::test_end_to_end".
_DURATION = re.compile(r"^(\d+(?:\.\d+)?)s (setup|call|teardown)\s+(\S+)$")


def summary(output: str) -> dict:
    """pytest's counts (passed, failed, skipped, errors, ...) from the last summary line of `output`; zero if absent.

    Raises ValueError when `output` has no summary line (pytest did not get to run the tests)."""
    lines = [line for line in output.splitlines() if re.search(r" in \d+(\.\d+)?s\b", line) and _COUNT.search(line)]
    if not lines:
        raise ValueError("no pytest summary line (e.g. '280 passed in 421.07s') in the test command's output")
    counts = {"passed": 0, "failed": 0, "skipped": 0, "errors": 0}
    for n, kind in _COUNT.findall(lines[-1].strip("= ")):
        counts["errors" if kind.startswith("error") else kind] = int(n)
    return counts


def slowest(output: str) -> list[dict]:
    """The `--durations` entries (test, phase, seconds), slowest first."""
    found = [_DURATION.match(line.strip()) for line in output.splitlines()]
    rows = [{"test": m[3], "when": m[2], "s": float(m[1])} for m in found if m]
    return sorted(rows, key=lambda r: -r["s"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=REPO / "benchmarks" / "results" / "test_suite.json")
    args, pytest_args = parser.parse_known_args(argv)
    command = [*COMMAND, *pytest_args]
    commit, load_before = git_commit(), os.getloadavg()
    start = time.perf_counter()
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in proc.stdout:
        sys.stdout.write(line)
        lines.append(line)
    code = proc.wait()
    wall = time.perf_counter() - start
    output = "".join(lines)
    counts = summary(output)
    info = machine_info()
    busy = load_before[0] > 1.0
    payload = {
        "command": shlex.join(command),
        "made_by": info["command"],
        "commit": commit,
        "machine": info["machine"],
        "date": info["date"],
        "exit_code": code,
        "wall_s": round(wall, 1),
        **counts,
        "slowest": slowest(output)[:8],
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_at_end": [round(x, 2) for x in info["load_average_at_end"]],
        "machine_busy": busy,
    }
    if busy:
        payload["provenance_note"] = (
            f"the machine was busy: load average {load_before[0]:.2f} before the run on "
            f"{os.cpu_count()} CPUs, so the wall time is above the idle one"
        )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.output, payload)
    print(f"test_suite: {wall / 60:.1f} min, {counts}, written to {args.output}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
