"""Liveness: which processes are hung, and whether the run advances, with a fake clock; the
supervisor kills and restarts one."""

from __future__ import annotations

import sys
import time

import pytest

from pabal.messages import Heartbeat
from pabal.runtime.liveness import LINK_QUIET_S, STAGES, Liveness, Progress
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


# ------------------------------------------------------------------ progress
PROCS = [("actor", 0), ("buffer", 0), ("learner", 0), ("owner", 0), ("evaluator", 0)]
PIDS = {proc: 100 + n for n, proc in enumerate(PROCS)}
COUNTER = {"actor": "env_steps", "buffer": "inserted", "learner": "updates", "owner": "updates"}


class Cluster:
    """The run's heartbeats, a second apart; the counters of the roles advancing grow."""

    def __init__(self) -> None:
        self.counts: dict[tuple[str, str], float] = {}

    def beat(self, proc, t: int, advancing: set[str], state: str) -> Heartbeat:
        role, index = proc
        names = [COUNTER.get(role), *AUX.get(role, ())]
        counters = {"buffer_fill": 100.0, "buffer_capacity": 1000.0}
        for name in filter(None, names):
            grows = role in advancing if name == COUNTER.get(role) else name in advancing
            self.counts[(role, name)] = self.counts.get((role, name), 0.0) + grows
            counters[name] = self.counts[(role, name)]
        return Heartbeat(role, index, "h", PIDS[proc], state, float(t), 0, counters)


AUX = {"actor": ("paused",), "learner": ("starved", "waiting")}


def run(progress: Progress, start: int, end: int, advancing: set[str], **states) -> None:
    for t in range(start, end + 1):
        beats = [progress.cluster.beat(p, t, advancing, states.get(p[0], "running")) for p in PROCS]
        progress.observe(beats, float(t))


def progress(min_fill: int = 50) -> Progress:
    p = Progress(timeout_s=10.0, heartbeat_timeout_s=5.0, processes=PROCS, min_fill=min_fill)
    p.cluster = Cluster()
    return p


EVERYONE = {"actor", "buffer", "learner", "owner"}


def test_a_run_whose_stages_all_advance_is_not_stalled():
    p = progress()
    run(p, 0, 60, EVERYONE)
    assert p.stall(60.0) is None


def test_actors_sending_where_no_buffer_listens_is_a_stall_named_there():
    """The forged flow for buffer -1: actors step on, everything after them stops."""
    p = progress()
    run(p, 0, 30, EVERYONE)
    run(p, 31, 45, {"actor"})
    assert p.stall(39.0) is None  # 9 s: within the timeout
    stall = p.stall(45.0)
    assert stall is not None and stall.stopped == ("inserts", "gradients", "updates")
    assert stall.where == "actors step, buffers receive nothing"
    assert stall.roles == ("actor", "buffer") and stall.since == 30.0
    assert stall.what == "inserts, gradients, updates"
    assert not p.resumed(stall)
    run(p, 46, 47, EVERYONE)
    assert p.resumed(stall) and p.stall(47.0) is None


@pytest.mark.parametrize(
    ("advancing", "where", "roles"),
    [
        ({"actor", "buffer"}, "buffers fill, learners compute nothing", ("buffer", "learner")),
        (
            {"actor", "buffer", "learner"},
            "learners compute, the owner applies nothing",
            ("learner", "owner"),
        ),
        (
            {"paused", "waiting"},
            "actors wait for buffer credit; learners wait for weights",
            ("actor", "buffer", "learner", "owner"),
        ),
        (set(), "nothing advances", ("actor", "buffer", "learner", "owner")),
    ],
)
def test_the_likely_place_is_the_first_stopped_stage_after_one_that_goes_on(
    advancing, where, roles
):
    p = progress()
    run(p, 0, 30, EVERYONE)
    run(p, 31, 41, advancing)
    stall = p.stall(41.0)
    assert stall is not None and (stall.where, stall.roles) == (where, roles)


def test_learners_are_not_expected_to_compute_before_the_buffers_fill():
    p = progress(min_fill=500)
    run(p, 0, 60, {"actor", "buffer"})  # a fill of 100 of the 500 they need
    assert p.stall(60.0) is None


def test_a_process_that_is_not_running_holds_the_clock_and_restarts_it():
    p = progress()
    run(p, 0, 30, EVERYONE)
    run(p, 31, 50, {"actor"}, owner="starting")  # the owner restarting: liveness's business
    assert p.stall(50.0) is None
    run(p, 51, 60, {"actor"})
    assert p.stall(60.0) is None  # 9 s since every process runs again
    assert p.stall(61.0).since == 51.0


def test_silence_is_liveness_business_not_a_stall():
    p = progress()
    run(p, 0, 30, EVERYONE)
    p.observe([], 45.0)  # nobody heard for 15 s: the link, or hung processes
    assert p.stall(45.0) is None


def test_a_restarted_process_counting_from_zero_again_is_no_advance():
    p = progress()
    run(p, 0, 30, EVERYONE)
    p.observe([Heartbeat("owner", 0, "h", 999, "running", 1.0, 1, {"updates": 5.0})], 31.0)
    assert p.last_advanced(STAGES[-1]) == 30.0
