"""Console scripts run by the end-to-end tests, each in its own process group: past its timeout (a hang, not a busy
machine) the whole group and every descendant are killed (`accelerate launch` workers, which torch's elastic agent
starts in sessions of their own, and a runner's lerobot-train children included, which would otherwise keep the
cores and the output pipes) and the test fails with the output so far."""

import contextlib
import os
import signal
import subprocess

import psutil
import pytest


def start(cmd: list[str], **popen) -> subprocess.Popen:
    """`cmd` started in a new process group (text mode; `popen`: Popen's other arguments)."""
    return subprocess.Popen(cmd, text=True, start_new_session=True, **popen)


def kill_tree(pid: int) -> None:
    """SIGKILL to the process group `pid` leads and to every descendant of `pid`, also those in a session of their own
    (a descendant left alive would hold the output pipes open, and reading them would never end)."""
    try:
        descendants = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        descendants = []
    os.killpg(pid, signal.SIGKILL)
    for child in descendants:
        with contextlib.suppress(psutil.NoSuchProcess):
            child.kill()


def finish(proc: subprocess.Popen, timeout: float) -> subprocess.CompletedProcess:
    """Waits for `proc` (from `start`); past `timeout` seconds kills its process tree and fails the test."""
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_tree(proc.pid)
        out, err = proc.communicate()
        shown = "".join(s[-6000:] for s in (out, err) if s)
        pytest.fail(f"{proc.args[:3]} hung past {timeout:.0f} s (process tree killed); its output:\n{shown}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_command(cmd: list[str], timeout: float, merge_stderr: bool = False, **popen) -> subprocess.CompletedProcess:
    """Runs `cmd` to its end with stdout and stderr captured (`merge_stderr`: both in stdout)."""
    stderr = subprocess.STDOUT if merge_stderr else subprocess.PIPE
    return finish(start(cmd, stdout=subprocess.PIPE, stderr=stderr, **popen), timeout)


def check_run(cmd: list[str], timeout: float, **popen) -> subprocess.CompletedProcess:
    """`run_command` with stderr in stdout, failing the test with the output when `cmd` exits non-zero."""
    proc = run_command(cmd, timeout, merge_stderr=True, **popen)
    assert proc.returncode == 0, f"{cmd[:3]} failed:\n{proc.stdout[-4000:]}"
    return proc
