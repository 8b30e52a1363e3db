"""A fork server: workers start as forks of a process that has already imported torch and the
runtime, instead of as new interpreters (about 2.5 s of imports each on a loaded 2-core node).

The server is forked from the launcher before the launcher opens its Zenoh session, and opens
none itself, so no Zenoh state crosses a fork: every worker opens its own session, as a new
interpreter would. Requests and exit reports travel over two pipes as JSON lines. A worker's
parent is the server, which exits when the launcher's end of the request pipe closes; workers
see their parent change and stop (`pabal.runtime.worker`).

If the server itself dies, its workers stop the same way; `ForkServer.alive` turns False, each
worker's exit is reported (as `ORPHANED_EXIT`) once it is gone, and the supervisor starts the
rest of the run's workers as new interpreters: a new server cannot be forked once the launcher
has a Zenoh session.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

# Imported once in the server, so that no fork pays for them.
PRELOAD = ("torch", "gymnasium", "pabal.runtime.worker", "pabal.env", "pabal.shield")
POLL_S = 0.05
# The first request waits for the server's imports, on a loaded node too.
START_TIMEOUT_S = 120.0
# The exit code reported for a worker that outlived a dead server: its real one went with it.
ORPHANED_EXIT = 1


class ForkServerGone(RuntimeError):
    """The fork server exited; start workers another way."""


class ForkedProcess:
    """A worker started by the server, with the part of `subprocess.Popen`'s interface the
    supervisor uses; its exit code comes from the server, which is its parent."""

    def __init__(self, server: ForkServer, pid: int) -> None:
        self.server = server
        self.pid = pid

    def poll(self) -> int | None:
        return self.server.exit_code(self.pid)

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(POLL_S / 5)
        return code


class ForkServer:
    """Forks the server now; `spawn` then starts `python -m MODULE ARGS...` commands in it."""

    def __init__(self, preload: tuple[str, ...] = PRELOAD) -> None:
        requests_r, self._requests = os.pipe()
        self._replies, replies_w = os.pipe()
        self.pid = os.fork()
        if self.pid == 0:  # the server
            os.close(self._requests)
            os.close(self._replies)
            code = 1
            try:
                _serve(requests_r, replies_w, preload)
                code = 0
            finally:
                os._exit(code)
        os.close(requests_r)
        os.close(replies_w)
        self._buffer = b""
        self._started: dict[int, int] = {}  # request id -> pid
        self._exits: dict[int, int] = {}  # pid -> exit code
        self._next_id = 0
        self.alive = True

    def spawn(self, argv: list[str], log: Path) -> ForkedProcess:
        """Start `argv` (`[python, "-m", module, *args]`) with output appended to `log`."""
        if argv[1:2] != ["-m"]:
            raise ValueError(f"the fork server runs `python -m module` commands, not {argv}")
        if not self.alive:
            raise ForkServerGone("the fork server exited")
        request = {"id": self._next_id, "module": argv[2], "args": argv[3:], "log": str(log)}
        self._next_id += 1
        try:
            os.write(self._requests, (json.dumps(request) + "\n").encode())
        except BrokenPipeError:  # it died since the last read
            self.alive = False
            raise ForkServerGone("the fork server exited") from None
        while request["id"] not in self._started:
            self._read(timeout=START_TIMEOUT_S)
            if not self.alive:
                raise ForkServerGone("the fork server exited")
        return ForkedProcess(self, self._started.pop(request["id"]))

    def exit_code(self, pid: int) -> int | None:
        if self.alive:
            self._read(timeout=0.0)
        if pid not in self._exits and not self.alive and not _running(pid):
            self._exits[pid] = ORPHANED_EXIT
        return self._exits.get(pid)

    def _read(self, timeout: float) -> None:
        ready, _, _ = select.select([self._replies], [], [], timeout)
        if not ready:
            if timeout > 0:
                raise RuntimeError("the fork server did not answer")
            return
        data = os.read(self._replies, 65536)
        if not data:
            self.alive = False
            with contextlib.suppress(ChildProcessError):
                os.waitpid(self.pid, 0)
            return
        self._buffer += data
        *lines, self._buffer = self._buffer.split(b"\n")
        for line in lines:
            reply = json.loads(line)
            if "started" in reply:
                self._started[reply["id"]] = reply["started"]
            else:
                self._exits[reply["pid"]] = reply["code"]

    def close(self) -> None:
        """End the server (its workers see their parent go and stop)."""
        os.close(self._requests)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(self.pid, 0)
        os.close(self._replies)


def _running(pid: int) -> bool:
    """Whether `pid` is still a live process (a zombie nobody reaped is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _serve(requests: int, replies: int, preload: tuple[str, ...]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the launcher's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    for module in preload:
        importlib.import_module(module)
    buffer, children = b"", set()
    while True:
        ready, _, _ = select.select([requests], [], [], POLL_S)
        if ready:
            data = os.read(requests, 65536)
            if not data:  # the launcher is gone
                return
            buffer += data
            *lines, buffer = buffer.split(b"\n")
            for line in lines:
                request = json.loads(line)
                pid = _fork_worker(request, requests, replies)
                children.add(pid)
                _reply(replies, {"id": request["id"], "started": pid})
        for pid in list(children):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                children.discard(pid)
                _reply(replies, {"pid": pid, "code": os.waitstatus_to_exitcode(status)})


def _fork_worker(request: dict, requests: int, replies: int) -> int:
    pid = os.fork()
    if pid != 0:
        return pid
    code = 1
    try:
        os.close(requests)
        os.close(replies)
        os.setsid()  # its own session, as the supervisor's new interpreters have
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        log = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115 (the process's)
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.argv = [request["module"], *request["args"]]
        code = importlib.import_module(request["module"]).main(request["args"]) or 0
    except SystemExit as exc:
        code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return pid  # not reached


def _reply(replies: int, message: dict) -> None:
    os.write(replies, (json.dumps(message) + "\n").encode())
