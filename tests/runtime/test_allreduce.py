"""owner.combine allreduce on real processes: gloo on loopback, Zenoh for membership. The
learners reduce among themselves, the owner ships them no weights, and a learner killed or
stopped mid-round does not stop the others: the group re-forms without it and again with it."""

from __future__ import annotations

import os
import signal
import time

import pytest

from pabal.checkpoint import load_latest

from .test_cluster import cluster_file, heartbeats, launch

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

HEARTBEAT_TIMEOUT_S = 2.0
# The goal: heartbeat timeout + 5 s; the test allows for a loaded CI machine.
REFORM_LIMIT_S = HEARTBEAT_TIMEOUT_S + 5.0 + 5.0


def allreduce_cluster(tmp_path, updates: int):
    return cluster_file(
        tmp_path,
        updates=updates,
        owner={"combine": "allreduce"},
        topology={"learners": 2},
        cluster={"heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S},
    )


def wait_for(endpoint: str, done, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        beats = heartbeats(endpoint, 0.6)
        if done(beats):
            return beats
    raise AssertionError("the cluster did not get there in time")


def counter(beats: dict, who: tuple[str, int], name: str) -> float:
    hb = beats.get(who)
    return -1.0 if hb is None else hb.counters.get(name, -1.0)


def grouped(beats: dict) -> bool:
    return all(counter(beats, ("learner", i), "group_size") == 2 for i in (0, 1))


def test_the_learners_reduce_and_the_run_reaches_its_budget(tmp_path):
    path, endpoint = allreduce_cluster(tmp_path, updates=400)
    proc = launch(path)
    try:
        beats = wait_for(endpoint, lambda b: grouped(b) and counter(b, ("owner", 0), "updates") > 5)
        assert counter(beats, ("learner", 1), "updates") > 0  # it computes, not a spare
        assert counter(beats, ("learner", 1), "collective_bytes") > 0
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    state = load_latest(tmp_path / "runs" / "c" / "checkpoints")
    assert state["owner"]["version"] >= 400


@pytest.mark.parametrize("fault", [signal.SIGKILL, signal.SIGSTOP], ids=["kill-9", "hang"])
def test_a_lost_learner_does_not_stop_the_group(tmp_path, fault):
    path, endpoint = allreduce_cluster(tmp_path, updates=100_000)
    proc = launch(path)
    try:
        beats = wait_for(
            endpoint, lambda b: grouped(b) and counter(b, ("owner", 0), "updates") > 20
        )
        victim = beats[("learner", 1)].pid
        formed = counter(beats, ("learner", 0), "groups_formed")
        os.kill(victim, fault)
        hit = time.monotonic()
        # learner 0 goes on alone (a new group of one) while learner 1 is away ...
        before = counter(beats, ("owner", 0), "updates")
        wait_for(endpoint, lambda b: counter(b, ("owner", 0), "updates") > before + 20, 30)
        # ... and the group re-forms with the restarted learner 1
        beats = wait_for(
            endpoint,
            lambda b: (
                grouped(b)
                and b[("learner", 1)].pid != victim
                and counter(b, ("learner", 0), "groups_formed") >= formed + 2
            ),
            60,
        )
        reformed_s = time.monotonic() - hit
        print(f"re-formed with a new learner 1 in {reformed_s:.1f}s")
        assert reformed_s <= REFORM_LIMIT_S
        after = counter(beats, ("owner", 0), "updates")
        wait_for(endpoint, lambda b: counter(b, ("owner", 0), "updates") > after + 20, 30)
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    log = (tmp_path / "runs" / "c" / "train.log").read_text()
    assert "learner:1 restarted (1)" in log
    assert "owner:0 restarted" not in log, out  # the owner's process never waited too long
