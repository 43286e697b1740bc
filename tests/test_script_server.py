"""tests/script_server.py: a served script gets the caller's arguments, folder, environment and pipes, exits with
the script's status, and dies with its caller (a test's timeout)."""

import os
import subprocess
import time

import psutil
import pytest

from tests.processes import run_command

SCRIPT = """
import os, sys, time
print("argv", sys.argv[1:], "cwd", os.getcwd(), "env", os.environ.get("SERVED_VALUE"), "stdin", repr(sys.stdin and sys.stdin.read()),
      flush=True)
print("to stderr", file=sys.stderr, flush=True)
if sys.argv[1] == "sleep":  # and a child, as the grid runner starts its scripts
    import subprocess
    child = subprocess.Popen(["sleep", "120"])
    open(sys.argv[2], "w").write(f"{os.getpid()} {child.pid}")
    time.sleep(120)
sys.exit(int(sys.argv[1]))
"""


def test_a_served_script_runs_as_its_own_process_would(script_server, tmp_path):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    env = os.environ | {"SERVED_VALUE": "42"}
    proc = run_command([str(script_server.python_script), str(script), "3", "x y"], 60, cwd=tmp_path, env=env,
                       stdin=subprocess.DEVNULL)  # fmt: skip
    assert proc.returncode == 3 and proc.stderr == "to stderr\n"
    assert proc.stdout == f"argv ['3', 'x y'] cwd {tmp_path} env 42 stdin ''\n"
    # A caller without a stdin: none in the script either (nor the client's socket, which would take fd 0).
    closed = run_command(["bash", "-c", 'exec "$0" "$1" 0 0<&-', str(script_server.python_script), str(script)], 60)
    assert closed.returncode == 0 and closed.stdout.endswith("stdin None\n")
    # A console script: its own argument parser, its exit status on a bad flag.
    bad = run_command([str(script_server.bin / "lerobot-contrastive-corrupt"), "--nope=1"], 60)
    assert bad.returncode == 2 and "unrecognized arguments: --nope=1" in bad.stderr
    # The runner takes its scripts from next to its python: the clients, not the installed scripts.
    where = run_command([str(script_server.python), "-c", "import sys; print(sys.executable)"], 60)
    assert where.stdout.strip() == str(script_server.python)


POOL = """
import multiprocessing
def square(x):
    return x * x
if __name__ == "__main__":
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        print(pool.map(square, [3]))
"""


def test_a_served_script_starts_spawned_workers_from_its_own_file(script_server, tmp_path):
    """A spawned (or forkserver) worker imports the script as __mp_main__ from its file: in a served script __main__
    is that file, not the server's module (a served lerobot-eval with async envs: tests/test_lerobot_integration.py)."""
    (tmp_path / "pool.py").write_text(POOL)
    proc = run_command([str(script_server.python_script), str(tmp_path / "pool.py")], 120, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0 and proc.stdout == "[9]\n", proc.stderr


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_a_served_script_dies_with_its_caller_and_takes_its_children(script_server, tmp_path):
    script, pid_file = tmp_path / "script.py", tmp_path / "pid"
    script.write_text(SCRIPT)
    with pytest.raises(pytest.fail.Exception, match="hung past 3 s"):
        run_command([str(script_server.python_script), str(script), "sleep", str(pid_file)], 3)
    pids = [int(p) for p in pid_file.read_text().split()]
    deadline = time.monotonic() + 10
    while not all(_gone(pid) for pid in pids):
        assert time.monotonic() < deadline, "the served script or its child outlived the caller"
        time.sleep(0.1)
