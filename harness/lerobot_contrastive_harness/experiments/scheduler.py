"""Runs jobs with dependencies on a fixed number of worker threads (the grid's "pairs": 2 workers).

Each job is a Python callable (in the grid: a chain of console-script subprocesses). A free worker takes the
FIRST job in list order whose dependencies have finished, so the list order is the priority. A failing job
does not stop the others; jobs that depend on it are skipped. Written by hand: concurrent.futures has no
dependencies between tasks, and the jobs are few and long (minutes to an hour each).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Job:
    name: str
    fn: Callable[[], object]
    after: tuple[str, ...] = ()


class JobsFailed(RuntimeError):
    """Some jobs raised (`errors`: name -> exception) or were skipped because a dependency failed."""

    def __init__(self, errors: dict[str, BaseException], skipped: list[str]):
        self.errors, self.skipped = errors, skipped
        lines = [f"{name}: {type(e).__name__}: {e}" for name, e in errors.items()]
        if skipped:
            lines.append(f"skipped (a dependency failed): {', '.join(skipped)}")
        super().__init__(f"{len(errors)} job(s) failed:\n" + "\n".join(lines))


def run_jobs(jobs: list[Job], workers: int = 2) -> None:
    """Runs every job once its `after` jobs have finished, at most `workers` at a time; raises JobsFailed."""
    names = [job.name for job in jobs]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate job names: {names}")
    unknown = {dep for job in jobs for dep in job.after} - set(names)
    if unknown:
        raise ValueError(f"jobs depend on unknown jobs: {sorted(unknown)}")
    pending, finished, failed, skipped = list(jobs), set(), {}, []
    running = 0
    cond = threading.Condition()

    def take() -> Job | None:
        nonlocal running
        with cond:
            while True:
                while doomed := [j for j in pending if set(j.after) & (set(failed) | set(skipped))]:
                    for job in doomed:
                        pending.remove(job)
                        skipped.append(job.name)
                ready = next((j for j in pending if set(j.after) <= finished), None)
                if ready is not None:
                    pending.remove(ready)
                    running += 1
                    return ready
                if not pending or running == 0:  # done, or nothing left that can become ready
                    cond.notify_all()
                    return None
                cond.wait()

    def worker() -> None:
        nonlocal running
        while (job := take()) is not None:
            try:
                job.fn()
                error = None
            except Exception as e:  # reported together at the end; the other jobs go on
                error = e
            with cond:
                running -= 1
                if error is None:
                    finished.add(job.name)
                else:
                    failed[job.name] = error
                cond.notify_all()

    threads = [threading.Thread(target=worker, name=f"grid-worker-{i}", daemon=True) for i in range(workers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    skipped += [job.name for job in pending]  # only left when a dependency cycle kept them waiting
    if failed or skipped:
        raise JobsFailed(failed, skipped)
