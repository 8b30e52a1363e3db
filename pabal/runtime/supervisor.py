"""Starts, watches and restarts this node's processes; stops them in order.

Workers are forks of a fork server that has imported torch and the runtime and was forked
before this process opened a Zenoh session (`pabal.runtime.forkserver`; or, without
`cluster.fork_workers`, new interpreters, as the router always is), so no Zenoh state crosses a
process boundary. Each child logs to `runs/<name>/logs/<role>-<index>.log`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path

from pabal.rundir import Event
from pabal.runtime.forkserver import ForkedProcess, ForkServer, ForkServerGone

MAX_BACKOFF_S = 30.0
# A process that ran this long before dying counts as having been healthy: its backoff and its
# run of consecutive failures start again from zero.
HEALTHY_S = 60.0


@dataclass
class Child:
    """One supervised process and its restart history."""

    name: str
    argv: list[str]
    log: Path
    worker: bool = True  # a PABAL worker: told its restart count, and heartbeats
    proc: subprocess.Popen | ForkedProcess | None = None
    restarts: int = 0
    streak: int = 0  # consecutive restarts without a healthy run in between
    restart_at: float | None = None
    started_at: float = 0.0
    recoveries: list[float] = field(default_factory=list)
    died_at: float | None = None


# A worker's exit code for input it cannot run with (a config its env rejects): restarting
# cannot mend that, so the run stops at once with the worker's own one-line error.
BAD_INPUT_EXIT = 2


class CannotRun(Exception):
    """A process kept failing past its restart budget, or exited for bad input (`bad_input`:
    the launcher then exits 2, as for a bad config of its own)."""

    def __init__(self, message: str, bad_input: bool = False) -> None:
        super().__init__(message)
        self.bad_input = bad_input


class Supervisor:
    """Restarts a crashed child after an exponential backoff.

    A child that keeps dying within `HEALTHY_S` of its start is given up after `max_restarts`
    such restarts in a row; one that dies after running healthily starts a fresh streak, so
    a run of days survives occasional crashes.
    """

    def __init__(self, max_restarts: int, backoff_s: float, fork_workers: bool = False) -> None:
        self.max_restarts = max_restarts
        self.backoff_s = backoff_s
        self.children: list[Child] = []
        self.stopping = False
        self.fork_workers = fork_workers
        self._forks: ForkServer | None = None
        self._forks_lost = False  # the fork server died and that was reported

    def add(self, name: str, argv: list[str], log: Path, worker: bool = True) -> Child:
        child = Child(name=name, argv=argv, log=log, worker=worker)
        self.children.append(child)
        return child

    def start_all(self) -> None:
        """Start every child; with `fork_workers`, the fork server first (call this before the
        process opens a Zenoh session)."""
        if self.fork_workers and self._forks is None:
            self._forks = ForkServer()
        for child in self.children:
            self._start(child)

    def _start(self, child: Child) -> None:
        child.log.parent.mkdir(parents=True, exist_ok=True)
        argv = [*child.argv, "--restarts", str(child.restarts)] if child.worker else child.argv
        with open(child.log, "ab") as log:
            log.write(f"--- start {time.strftime('%H:%M:%S')} restarts={child.restarts}\n".encode())
            log.flush()
        if child.worker and self._forks is not None and self._forks.alive:
            try:
                child.proc = self._forks.spawn(argv, child.log)
            except ForkServerGone:
                child.proc = self._popen(argv, child.log)
        else:
            child.proc = self._popen(argv, child.log)
        child.started_at = time.monotonic()
        if child.died_at is not None:
            child.recoveries.append(child.started_at - child.died_at)
            child.died_at = None

    @staticmethod
    def _popen(argv: list[str], path: Path) -> subprocess.Popen:
        with open(path, "ab") as log:
            return subprocess.Popen(
                argv,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                start_new_session=True,
            )

    def poll(self) -> list[Event]:
        """Restart what died (after its backoff); returns what happened, for the log."""
        events: list[Event] = []
        now = time.monotonic()
        if self._forks is not None and not self._forks.alive and not self._forks_lost:
            self._forks_lost = True
            events.append(Event("fork_server_exited", {"pid": self._forks.pid}))
        for child in self.children:
            if child.proc is None or self.stopping:
                continue
            code = child.proc.poll()
            if code is None:
                continue
            if child.restart_at is None and code == BAD_INPUT_EXIT and child.worker:
                raise CannotRun(f"{child.name} cannot run: {_last_line(child.log)}", bad_input=True)
            if child.restart_at is None:
                child.died_at = now
                if now - child.started_at >= HEALTHY_S:
                    child.streak = 0
                if child.streak >= self.max_restarts:
                    raise CannotRun(
                        f"{child.name} exited with {code} after {child.streak} restarts in a row"
                    )
                delay = min(self.backoff_s * 2**child.streak, MAX_BACKOFF_S)
                child.restart_at = now + delay
                events.append(
                    Event("exited", {"process": child.name, "code": code, "restart_in_s": delay})
                )
            elif now >= child.restart_at:
                child.restarts += 1
                child.streak += 1
                child.restart_at = None
                self._start(child)
                events.append(
                    Event("restarted", {"process": child.name, "restarts": child.restarts})
                )
        return events

    def kill_hung(self, silent_for: Callable[[str, int, float], float | None]) -> list[Event]:
        """SIGKILL every worker that `silent_for(name, pid, started_at)` calls hung; `poll`
        then restarts it like a crashed one (with the same backoff and restart budget)."""
        events: list[Event] = []
        for child in self.children:
            if self.stopping or not child.worker or child.proc is None:
                continue
            if child.proc.poll() is not None:
                continue
            silent = silent_for(child.name, child.proc.pid, child.started_at)
            if silent is not None:
                _signal(child, signal.SIGKILL)
                events.append(Event("hung", {"process": child.name, "silent_s": silent}))
        return events

    def restart(self, roles: Collection[str]) -> list[str]:
        """Stop (SIGTERM) every running worker whose process is led by one of `roles`; `poll`
        restarts each like a crashed one. The names of those stopped."""
        if self.stopping:
            return []
        led = [c for c in self.children if c.worker and c.name.partition(":")[0] in roles]
        running = [c for c in led if c.proc is not None and c.proc.poll() is None]
        for child in running:
            _signal(child, signal.SIGTERM)
        return [c.name for c in running]

    def alive(self) -> dict[str, bool]:
        return {c.name: c.proc is not None and c.proc.poll() is None for c in self.children}

    def stop_all(self, timeout_s: float, later: tuple[tuple[str, ...], ...] = ()) -> None:
        """SIGTERM everyone in stages: first all but those named in `later`, then each of its
        groups in turn once the previous stage is gone; SIGKILL what outlives `timeout_s`."""
        self.stopping = True
        named = {name for group in later for name in group}
        stages = [[c for c in self.children if c.name not in named]]
        stages += [[c for c in self.children if c.name in group] for group in later]
        for stage in stages:
            for child in stage:
                _signal(child, signal.SIGTERM)
            deadline = time.monotonic() + timeout_s
            for child in stage:
                if child.proc is None:
                    continue
                try:
                    child.proc.wait(max(deadline - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    _signal(child, signal.SIGKILL)
                    child.proc.wait()
        if self._forks is not None:
            self._forks.close()
            self._forks = None


def _signal(child: Child, sig: int) -> None:
    if child.proc is not None and child.proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            child.proc.send_signal(sig)


def python_module(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def _last_line(log: Path) -> str:
    """The last non-empty line of a child's log (its error), or a pointer to the log."""
    try:
        lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        lines = []
    return lines[-1].strip() if lines else f"see {log}"
