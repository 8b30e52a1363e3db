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
    s.add("x:0", CRASH, tmp_path / "x.log", worker=False)
    s.start_all()
    with pytest.raises(CannotRun, match="x:0 exited with 3 after 3 restarts in a row") as raised:
        poll_until(s, lambda e: False)
    assert not raised.value.bad_input
    log = (tmp_path / "x.log").read_text()
    assert log.count("--- start") == 4


def test_healthy_run_resets_the_streak(tmp_path, monkeypatch):
    monkeypatch.setattr(sup, "HEALTHY_S", 0.0)  # every run counts as healthy
    s = Supervisor(max_restarts=1, backoff_s=0.05)
    child = s.add("x:0", CRASH, tmp_path / "x.log", worker=False)
    s.start_all()
    events = poll_until(s, lambda e: sum(x.kind == "restarted" for x in e) >= 4)
    exits = [x for x in events if x.kind == "exited"]
    assert child.restarts >= 4 and exits
    assert all(x.fields["restart_in_s"] == 0.05 and x.fields["code"] == 3 for x in exits)
    assert all(x.line() == "x:0 exited with 3; restart in 0.1s" for x in exits)
    s.stop_all(timeout_s=5)


def test_stop_all_stops_in_stages_each_after_the_previous_is_gone(tmp_path):
    order = tmp_path / "order"
    # Each child, on SIGTERM, lingers a little and then notes its name: a later stage must
    # not be signalled before an earlier one has exited.
    linger = (
        "import signal, sys, time\n"
        "def stop(*_):\n"
        "    time.sleep(0.3)\n"
        "    open(sys.argv[2], 'a').write(sys.argv[1] + '\\n')\n"
        "    sys.exit(0)\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "open(sys.argv[2] + '.' + sys.argv[1], 'w').close()\n"
        "while True: time.sleep(0.05)\n"
    )
    s = Supervisor(max_restarts=0, backoff_s=0.05)
    for name in ("router", "owner:0", "actor:0", "evaluator:0", "buffer:0"):
        argv = [sys.executable, "-c", linger, name, str(order)]
        s.add(name, argv, tmp_path / f"{name}.log", worker=False)
    s.start_all()
    deadline = time.monotonic() + 30
    while len(list(tmp_path.glob("order.*"))) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)  # every child has its handler installed
    s.stop_all(timeout_s=10, later=(("evaluator:0", "owner:0"), ("router",)))
    stopped = order.read_text().split()
    assert set(stopped[:2]) == {"actor:0", "buffer:0"}
    assert set(stopped[2:4]) == {"evaluator:0", "owner:0"} and stopped[4] == "router"


def test_a_worker_exiting_for_bad_input_stops_the_run_at_once_with_its_error(tmp_path):
    bad = [
        sys.executable,
        "-c",
        "print('pabal worker: error: env.kwargs: nope'); raise SystemExit(2)",
    ]
    s = Supervisor(max_restarts=3, backoff_s=0.05)
    s.add("actor:0", bad, tmp_path / "a.log")
    s.start_all()
    with pytest.raises(
        CannotRun, match=r"actor:0 cannot run: pabal worker: error: env\.kwargs: nope"
    ) as raised:
        poll_until(s, lambda e: False)
    assert raised.value.bad_input  # the launcher exits 2, as for its own bad input
    assert (tmp_path / "a.log").read_text().count("--- start") == 1  # not restarted
