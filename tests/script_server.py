"""A fork server for the console scripts of the end-to-end tests: LeRobot imported once, each script a fork of it.

Every `lerobot-train` / `lerobot-eval` (and dataset tool) process spends most of a micro run importing LeRobot
(`lerobot.scripts.lerobot_train` imports every policy, torch._dynamo and diffusers): ~10 s of a core on this AMD
machine, ~5.6 s on the Intel one (benchmarks/README.md), for 2-4 training steps; the grid tests start ~60 of them.

`ScriptServer` makes a folder that is this virtual environment seen from elsewhere (its pyvenv.cfg, its lib/, its
python), whose bin/ holds a small client in place of each script of SCRIPTS and links to all the others. A harness
started with that python (the grid runner takes its scripts from next to `sys.executable`), or with that bin/ first
on PATH (a shell script), runs the scripts through the client; `bin/python-script FILE ...` runs a harness file itself
in the server, as `python FILE ...` would. The client hands its stdin, stdout, stderr, arguments, environment and
working folder to the server (one process, one thread, the scripts' modules imported), which forks a supervisor per
call, which forks the script: it takes the client's file descriptors, environment, folder and argv, runs the installed
console script's file as __main__ (as Python runs it; multiprocessing's spawn and forkserver start from that file) and
exits with its status, which the client exits with. A client that dies (a test's timeout kills its process tree) or is terminated takes its script
with it: the supervisor sees the socket close and kills the script's process group and every descendant.

The scripts run LeRobot's code as installed, on the same arguments and environment, only not freshly imported. The
tests that need a fresh process (plugin discovery at start, the clean start and exit, `accelerate launch`, the async
envs' forkserver, the fake Hub's sitecustomize, the plugin through stock console scripts) start the real scripts:
tests/test_lerobot_integration.py, test_clean_start.py, test_multiprocess.py, test_hub.py, ...

    python -m tests.script_server SOCKET SCRIPTS_BIN  # "ready" on stdout once imported; ends when stdin closes
"""

import atexit
import contextlib
import importlib
import json
import os
import runpy
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from importlib.metadata import entry_points
from pathlib import Path

import psutil

from tests.processes import kill_tree

# The console scripts served (the others in bin/ are links to the real ones).
SCRIPTS = (
    "lerobot-train",
    "lerobot-eval",
    "lerobot-edit-dataset",
    "lerobot-contrastive-import",
    "lerobot-contrastive-annotate",
    "lerobot-contrastive-corrupt",
)
# `bin/python-script FILE ARGS...` runs a Python file as `python FILE ARGS...` would (runpy, as __main__), in a fork
# of the server: a harness (grid runner, benchmark) without its own start and imports (LeRobot's, torch's, gym's).
PYTHON_SCRIPT = "python-script"
# Imported by the server too, that the scripts import on their own later: LeRobot's video decoder (every training's
# dataset, ~0.5 s) and pyplot (every report a harness writes, ~1 s).
PRELOAD = ("torchcodec.decoders", "matplotlib.pyplot")
# Environment the server imports under (what the runner gives every script: read at import by torch and the hub).
SERVER_ENV = {"OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
REPO_ROOT = Path(__file__).resolve().parents[1]

# The client, `bin/<script>` (no site: it only needs the standard library, and starts in ~20 ms).
CLIENT = """#!{python} -IS
import json, os, signal, socket, sys
closed = []
for fd in (0, 1, 2):  # a closed stdin, stdout or stderr is closed in the script too; /dev/null holds its number here
    try:
        os.fstat(fd)
    except OSError:
        closed.append(fd)
        os.dup2(os.open(os.devnull, os.O_RDWR), fd)  # before the socket would take the number
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect({socket!r})
request = json.dumps({{"script": {name!r}, "argv": sys.argv, "env": dict(os.environ), "cwd": os.getcwd(),
                      "closed": closed}}).encode()
socket.send_fds(s, [len(request).to_bytes(8, "little")], [0, 1, 2])
s.sendall(request)
for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):  # the socket closes, the server kills the script
    signal.signal(sig, lambda *_: os._exit(128 + 15))
reply = b""
while len(reply) < 4 and (chunk := s.recv(4 - len(reply))):
    reply += chunk
if len(reply) < 4:
    sys.exit("script server: no exit status (the server died)")
code = int.from_bytes(reply, "little", signed=True)
if code < 0:  # killed by a signal: die of the same one, as the script did
    signal.signal(-code, signal.SIG_DFL)
    os.kill(os.getpid(), -code)
sys.exit(code)
"""


def _entry(name: str):
    """The installed console script's entry point (what bin/<name> imports and calls)."""
    (ep,) = entry_points(group="console_scripts", name=name)
    return ep


def _recv_exactly(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise EOFError("client closed the connection")
        data += chunk
    return data


def _run_script(request: dict, fds: list[int], scripts_bin: Path) -> None:
    """In the forked script process: the client's stdio, folder, environment and argv, then the script's file (the
    installed console script of `scripts_bin`, or the python file of `python-script FILE`)."""
    os.setpgid(0, 0)  # a process group of its own, as tests/processes.py starts a script (kill_tree ends it)
    for target, fd in zip((0, 1, 2), fds, strict=True):
        os.dup2(fd, target)
    for fd in fds:
        if fd > 2:
            os.close(fd)
    for fd in request["closed"]:  # closed in the caller: closed here, and None in sys, as Python starts then
        os.close(fd)
        setattr(sys, ("stdin", "stdout", "stderr")[fd], None)
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    sys.argv = list(request["argv"][1:] if request["script"] == PYTHON_SCRIPT else request["argv"])
    # The file runs as __main__, as `python FILE` (a harness) or the installed console script itself would run (so
    # multiprocessing's spawn and forkserver start their children from that file, not from this module).
    script = os.path.abspath(sys.argv[0] if request["script"] == PYTHON_SCRIPT else scripts_bin / request["script"])
    sys.path[0] = os.path.dirname(script)  # as `python FILE` sets it
    code = 0
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as exit_:
        code = exit_.code
    except BaseException:  # noqa: BLE001 - shown as the interpreter shows it (sys.excepthook), then status 1
        sys.excepthook(*sys.exc_info())
        code = 1
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    with contextlib.suppress(BaseException):
        atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code & 0xFF)


def _supervise(conn: socket.socket, scripts_bin: Path) -> None:
    """In a forked supervisor: reads one request, forks its script, kills it if the client goes, returns its
    status to the client."""
    header, fds, _, _ = socket.recv_fds(conn, 8, 3)
    request = json.loads(_recv_exactly(conn, int.from_bytes(header, "little")))
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    pid = os.fork()
    if pid == 0:
        conn.close()
        _run_script(request, fds, scripts_bin)
    for fd in fds:
        os.close(fd)
    pidfd = os.pidfd_open(pid)
    poller = select.poll()
    poller.register(pidfd, select.POLLIN)
    poller.register(conn, select.POLLIN | select.POLLHUP)
    if pidfd not in {fd for fd, _ in poller.poll()}:  # the client is gone (or wrote, which it never does)
        kill_tree(pid)  # as tests/processes.py kills a timed-out script: it and every descendant
    _, status = os.waitpid(pid, 0)
    with contextlib.suppress(OSError):
        conn.sendall(os.waitstatus_to_exitcode(status).to_bytes(4, "little", signed=True))


def serve(path: str, scripts_bin: str) -> None:
    """Imports the scripts' modules, then forks a supervisor per connection on the unix socket `path`; writes
    "ready" on its stdout (what the imports print goes to its stderr) and ends when its stdin closes."""
    ready = os.dup(1)
    os.dup2(2, 1)
    for name in SCRIPTS:  # the modules of the installed scripts (`scripts_bin`), which the forks then run
        _entry(name).load()
    for module in PRELOAD:
        with contextlib.suppress(Exception):  # one that fails to import is left to fail in the script, as it would
            importlib.import_module(module)
    # pyarrow's jemalloc starts a background thread at import, which Python 3.12 warns of at each fork; jemalloc
    # forks safely (its pthread_atfork handlers), as in every fork-started DataLoader worker after a dataset import.
    warnings.filterwarnings("ignore", "This process .* is multi-threaded", DeprecationWarning)
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the supervisors are reaped by the kernel
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(64)
    sys.stdout.flush()  # nothing buffered left for the forks to write again
    sys.stderr.flush()
    os.write(ready, b"ready\n")
    os.close(ready)
    while True:
        if sys.stdin in select.select([server, sys.stdin], [], [])[0]:  # the test process is gone (or done)
            for child in psutil.Process().children(recursive=True):  # every supervisor, script and their children
                with contextlib.suppress(psutil.NoSuchProcess):
                    child.kill()
            os._exit(0)
        conn, _ = server.accept()
        if os.fork() == 0:
            server.close()
            try:
                _supervise(conn, Path(scripts_bin))
            except BaseException:  # noqa: BLE001
                traceback.print_exc()
            finally:
                os._exit(0)
        conn.close()


class InstalledScripts:
    """In place of a ScriptServer (same attributes): the installed scripts and this python, each a fresh process."""

    python = python_script = Path(sys.executable)
    bin = Path(sys.executable).parent


def script_runner(folder: Path):
    """A ScriptServer in `folder`, or InstalledScripts where this python is not a virtual environment's (the server's
    folder copies one) or FRESH_SCRIPTS=1 is set (to rule the server out when a served run fails)."""
    if os.environ.get("FRESH_SCRIPTS") == "1" or not (Path(sys.prefix) / "pyvenv.cfg").exists():
        return contextlib.nullcontext(InstalledScripts())
    return ScriptServer(folder)


class ScriptServer:
    """The server and the environment folder whose bin/ runs SCRIPTS through it (a context manager).

    `python`: the folder's python (start a harness with it: its scripts are then served); `bin`: its bin/ (put it
    first on PATH); `python_script`: `[python_script, FILE, ...]` runs a harness file in a fork of the server."""

    def __init__(self, folder: Path, timeout: float = 600.0):
        self.folder, self.timeout = Path(folder), timeout
        self.bin = self.folder / "bin"
        self.python = self.bin / "python"
        self.python_script = self.bin / PYTHON_SCRIPT
        self._sockdir = tempfile.mkdtemp(prefix="scripts")  # a unix socket path is at most 107 bytes
        self.socket = os.path.join(self._sockdir, "s")
        self.proc: subprocess.Popen | None = None

    def _make_environment(self) -> None:
        venv = Path(sys.prefix)
        self.bin.mkdir(parents=True)
        shutil.copy(venv / "pyvenv.cfg", self.folder / "pyvenv.cfg")
        for sub in ("lib", "lib64", "include", "share"):
            if (venv / sub).exists():
                (self.folder / sub).symlink_to(venv / sub)
        for entry in (venv / "bin").iterdir():
            if entry.name not in SCRIPTS:
                (self.bin / entry.name).symlink_to(entry)
        for name in (*SCRIPTS, PYTHON_SCRIPT):
            script = self.bin / name
            script.write_text(CLIENT.format(python=self.python, socket=self.socket, name=name))
            script.chmod(0o755)

    def __enter__(self) -> "ScriptServer":
        self._make_environment()
        log = open(self.folder / "server.log", "w")  # noqa: SIM115 - the server's stderr, open while it runs
        env = {**os.environ, **SERVER_ENV}
        command = [str(self.python), "-m", "tests.script_server", self.socket, str(Path(sys.prefix) / "bin")]
        self.proc = subprocess.Popen(command, cwd=REPO_ROOT,
                                     env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                                     text=True, start_new_session=True)  # fmt: skip
        log.close()
        deadline = time.monotonic() + self.timeout
        while not select.select([self.proc.stdout], [], [], 5)[0]:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.__exit__()
                raise RuntimeError(f"script server did not start:\n{(self.folder / 'server.log').read_text()}")
        if self.proc.stdout.readline().strip() != "ready":
            self.__exit__()
            raise RuntimeError(f"script server failed:\n{(self.folder / 'server.log').read_text()}")
        return self

    def __exit__(self, *exc) -> None:
        if self.proc is not None:
            self.proc.stdin.close()  # the server kills what it started and ends (as when this process dies)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                kill_tree(self.proc.pid)
                self.proc.wait()
            self.proc.stdout.close()
        shutil.rmtree(self._sockdir, ignore_errors=True)


if __name__ == "__main__":
    serve(sys.argv[1], sys.argv[2])
