"""The supervisor: backoff, giving up on a crash loop, and forgiving a healthy past."""

from __future__ import annotations

import sys
import time

import pytest

from pabal.rundir import Event
from pabal.runtime import supervisor as sup
from pabal.runtime.supervisor import CannotRun, Supervisor

CRASH = [sys.executable, "-c", "import sys; sys.exit(3)"]


def poll_until(s: Supervisor, predicate, timeout: float = 30.0) -> list[Event]:
    events: list[Event] = []
    deadline = time.monotonic() + timeout
    while not predicate(events):
        if time.monotonic() > deadline:
            raise AssertionError(events)
        events += s.poll()
        time.sleep(0.02)
    return events


def test_crash_loop_is_given_up_with_growing_backoff(tmp_path):
    s = Supervisor(max_restarts=3, backoff_s=0.05)
    s.add("x:0", CRASH, tmp_path / "x.log", essential=False)
    s.start_all()
    with pytest.raises(CannotRun, match="x:0 exited with 3 after 3 restarts in a row"):
        poll_until(s, lambda e: False)
    log = (tmp_path / "x.log").read_text()
    assert log.count("--- start") == 4


def test_healthy_run_resets_the_streak(tmp_path, monkeypatch):
    monkeypatch.setattr(sup, "HEALTHY_S", 0.0)  # every run counts as healthy
    s = Supervisor(max_restarts=1, backoff_s=0.05)
    child = s.add("x:0", CRASH, tmp_path / "x.log", essential=False)
    s.start_all()
    events = poll_until(s, lambda e: sum(x.kind == "restarted" for x in e) >= 4)
    exits = [x for x in events if x.kind == "exited"]
    assert child.restarts >= 4 and exits
    assert all(x.fields["restart_in_s"] == 0.05 and x.fields["code"] == 3 for x in exits)
    assert all(x.line() == "x:0 exited with 3; restart in 0.1s" for x in exits)
    s.stop_all(timeout_s=5)
