"""Where a result file came from: command, commit, date, machine, torch threads and load average.

Both subpackages write it into their result files (the grid runners' summaries in `experiments`, the benchmarks'
files in `benchmarking`); it imports neither, so neither subpackage has to import the other for it."""

import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path


def machine_info() -> dict:
    """Command, commit, date (UTC), machine, torch version, threads and load average, for the result files.

    torch_threads is None in a process that has not imported torch (a runner whose children train: their threads
    are in their commands); importing torch here would cost such a process seconds."""
    torch = sys.modules.get("torch")
    return {
        "command": shlex.join([".venv/bin/python", _relative(sys.argv[0]), *sys.argv[1:]]),
        "commit": git_commit(),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, {_cpu_model()}",
        "torch": importlib.metadata.version("torch"),
        "torch_threads": torch.get_num_threads() if torch else None,
        "load_average_at_end": os.getloadavg(),
    }


def git_commit() -> str:
    """The checkout's HEAD commit, with "+dirty" when tracked files differ from it; "unknown" outside git.

    benchmarks/results/ is left out: a measuring run rewrites its own tracked result files there as it goes
    (`--results_dir=benchmarks/results`), which changes no code."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ":(top)",
                                ":(top,exclude)benchmarks/results"], capture_output=True, text=True,
                               check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _relative(path: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return path


def _cpu_model() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.platform()
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "unknown CPU")
