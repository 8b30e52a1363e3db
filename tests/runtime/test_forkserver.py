"""The fork server: workers forked from a preloaded process, with exit codes, signals, logs and
restarts as the supervisor expects of new interpreters."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from pabal.runtime.forkserver import ORPHANED_EXIT, ForkServer, ForkServerGone
from pabal.runtime.supervisor import Supervisor, python_module

CHILD = "pabal.testing.child"


@pytest.fixture
def server():
    forks = ForkServer(preload=("pabal.testing.child",))
    yield forks
    forks.close()


def test_a_fork_runs_the_module_with_its_output_in_the_log(server, tmp_path):
    log = tmp_path / "c.log"
    proc = server.spawn(python_module(CHILD, "--exit", "3"), log)
    assert proc.wait(timeout=30) == 3 and proc.poll() == 3
    text = log.read_text()
    assert f"child pid={proc.pid} ppid={server.pid}" in text


def test_signals_and_timeouts_as_popen_has_them(server, tmp_path):
    proc = server.spawn(python_module(CHILD, "--sleep", "60"), tmp_path / "c.log")
    assert proc.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=0.2)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL
    proc.send_signal(signal.SIGKILL)  # already gone: nothing happens


def test_only_module_commands_are_forked(server, tmp_path):
    with pytest.raises(ValueError, match="python -m module"):
        server.spawn([sys.executable, "-c", "pass"], tmp_path / "c.log")


def test_the_supervisor_restarts_a_crashed_fork_faster_than_an_interpreter_starts(tmp_path):
    s = Supervisor(max_restarts=3, backoff_s=0.05, fork_workers=True)
    child = s.add("x:0", python_module(CHILD, "--exit", "5"), tmp_path / "x.log")
    s.start_all()
    deadline = time.monotonic() + 30
    kinds: list[str] = []
    while kinds.count("restarted") < 2 and time.monotonic() < deadline:
        kinds += [e.kind for e in s.poll()]
        time.sleep(0.01)
    assert kinds[:4] == ["exited", "restarted", "exited", "restarted"]
    log = (tmp_path / "x.log").read_text()
    assert "restarts=1" in log and "restarts=2" in log  # each life told its count
    assert max(child.recoveries) < 1.0  # backoff and a fork, no interpreter start
    s.stop_all(timeout_s=5)
    assert s._forks is None


def test_a_dead_server_reports_its_workers_gone_and_refuses_new_ones(tmp_path):
    forks = ForkServer(preload=("pabal.testing.child",))
    proc = forks.spawn(python_module(CHILD, "--sleep", "0.5", "--exit", "4"), tmp_path / "c.log")
    os.kill(forks.pid, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while forks.exit_code(proc.pid) is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not forks.alive
    assert proc.poll() == ORPHANED_EXIT  # its own code went with the server
    with pytest.raises(ForkServerGone):
        forks.spawn(python_module(CHILD), tmp_path / "d.log")
    forks.close()


def test_after_the_server_dies_the_supervisor_restarts_workers_as_interpreters(tmp_path):
    s = Supervisor(max_restarts=3, backoff_s=0.05, fork_workers=True)
    s.add("x:0", python_module(CHILD, "--sleep", "0.5"), tmp_path / "x.log")
    s.start_all()
    server = s._forks.pid
    deadline = time.monotonic() + 60
    log = tmp_path / "x.log"
    while "ppid=" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.02)  # the first life has told its parent before the parent is killed
    os.kill(server, signal.SIGKILL)
    kinds: list[str] = []
    while "restarted" not in kinds and time.monotonic() < deadline:
        kinds += [e.kind for e in s.poll()]
        time.sleep(0.02)
    assert kinds == ["fork_server_exited", "exited", "restarted"]

    def lives() -> list[str]:
        return [line for line in log.read_text().splitlines() if "ppid=" in line]

    while len(lives()) < 2 and time.monotonic() < deadline:  # a new interpreter starts slowly
        time.sleep(0.05)
    s.stop_all(timeout_s=10)
    first, second = lives()[:2]
    assert f"ppid={server}" in first and f"ppid={server}" not in second


def test_a_request_to_a_server_that_just_died_is_refused_cleanly(tmp_path):
    forks = ForkServer(preload=("pabal.testing.child",))
    os.kill(forks.pid, signal.SIGKILL)
    os.waitpid(forks.pid, 0)  # gone before the supervisor has read its pipe's end
    with pytest.raises(ForkServerGone):
        forks.spawn(python_module(CHILD), tmp_path / "d.log")
    assert not forks.alive
    forks.close()
