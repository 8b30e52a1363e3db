"""Liveness: which processes are hung, with a fake clock; the supervisor kills and restarts one."""

from __future__ import annotations

import sys
import time

from pabal.messages import Heartbeat
from pabal.runtime.liveness import LINK_QUIET_S, Liveness
from pabal.runtime.supervisor import Supervisor


def beat(role: str, pid: int, state: str = "running", index: int = 0) -> Heartbeat:
    return Heartbeat(role, index, "h", pid, state, 1.0, 0, {})


def heard(live: Liveness, start: float, end: float, *beats: Heartbeat) -> None:
    """The given processes heartbeat every second from `start` to `end`."""
    t = start
    while t <= end:
        live.observe(list(beats), t)
        t += 1.0


def test_a_silent_process_is_hung_after_the_timeout_while_others_are_heard():
    live = Liveness(timeout_s=5.0, startup_timeout_s=60.0)
    heard(live, 0.0, 10.0, beat("actor", 11), beat("owner", 12))
    heard(live, 11.0, 16.0, beat("owner", 12))  # the actor goes silent after t = 10
    assert live.silent_for("actor:0", 11, started_at=0.0, now=15.0) is None
    assert live.silent_for("actor:0", 11, started_at=0.0, now=16.0) == 6.0
    assert live.silent_for("owner:0", 12, started_at=0.0, now=16.0) is None


def test_a_starting_process_has_the_startup_timeout():
    live = Liveness(timeout_s=5.0, startup_timeout_s=60.0)
    heard(live, 0.0, 0.0, beat("actor", 11, "starting"))
    heard(live, 1.0, 70.0, beat("owner", 12))
    assert live.silent_for("actor:0", 11, started_at=0.0, now=59.0) is None
    assert live.silent_for("actor:0", 11, started_at=0.0, now=61.0) == 61.0
    # A new life (another pid) has not beaten yet: the startup timeout from its start.
    assert live.silent_for("actor:0", 13, started_at=50.0, now=70.0) is None
    assert live.silent_for("actor:0", 13, started_at=5.0, now=70.0) == 65.0


def test_nobody_heard_is_the_link_not_the_processes():
    live = Liveness(timeout_s=5.0, startup_timeout_s=60.0)
    heard(live, 0.0, 10.0, beat("actor", 11), beat("owner", 12))
    # The router is down from t = 10 to 30: nothing is hung while nothing is heard ...
    assert live.silent_for("actor:0", 11, 0.0, now=10.0 + LINK_QUIET_S + 1) is None
    assert live.silent_for("actor:0", 11, 0.0, now=29.0) is None
    # ... and when it is back, each process's silence counts from then.
    heard(live, 30.0, 36.0, beat("owner", 12))
    assert live.silent_for("actor:0", 11, 0.0, now=34.0) is None
    assert live.silent_for("actor:0", 11, 0.0, now=36.0) == 6.0


def test_nothing_heard_yet_is_never_hung():
    live = Liveness(timeout_s=5.0, startup_timeout_s=60.0)
    assert live.silent_for("actor:0", 11, 0.0, now=1000.0) is None


def test_the_supervisor_kills_a_hung_worker_and_restarts_it(tmp_path):
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    s = Supervisor(max_restarts=2, backoff_s=0.05)
    hung = s.add("actor:0", sleeper, tmp_path / "a.log")
    s.add("router", sleeper, tmp_path / "r.log", worker=False)  # no heartbeats: never judged
    s.start_all()
    first = hung.proc.pid
    asked = []

    def silent_for(name, pid, started_at):
        asked.append(name)
        return 7.5 if pid == first else None

    events = s.kill_hung(silent_for)
    assert asked == ["actor:0"]
    assert [(e.kind, e.fields) for e in events] == [
        ("hung", {"process": "actor:0", "silent_s": 7.5})
    ]
    assert events[0].line() == "actor:0 sent no heartbeat for 7.5s; killed"
    deadline = time.monotonic() + 30
    kinds: list[str] = []
    while "restarted" not in kinds and time.monotonic() < deadline:
        kinds += [e.kind for e in s.poll()]
        time.sleep(0.02)
    assert kinds == ["exited", "restarted"] and hung.proc.pid != first and hung.restarts == 1
    assert s.kill_hung(silent_for) == []  # the new life is not the hung one
    s.stop_all(timeout_s=5)
