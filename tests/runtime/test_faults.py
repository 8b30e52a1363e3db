"""Fault injection: kill -9 each kind of process of a running cluster; each comes back."""

from __future__ import annotations

import os
import signal
import time

import pytest

from pabal.checkpoint import load_latest

from .test_cluster import cluster_file, heartbeats, launch

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

# The goal is 5 s (pabal/testing/soak.py measures it); the test allows for a loaded CI machine.
RECOVERY_LIMIT_S = 10.0
# One process of each kind. Learner 0 runs in the owner's process, so learner 1 is the learner
# process of its own; 6 roles heartbeat.
VICTIMS = [("actor", 0), ("buffer", 0), ("learner", 1), ("evaluator", 0), ("owner", 0)]
ROLES = 6


def wait_for_updates(endpoint: str, at_least: float, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        beats = heartbeats(endpoint, 1.2)
        owner = beats.get(("owner", 0))
        if (
            owner is not None
            and owner.counters.get("updates", -1) >= at_least
            and len(beats) == ROLES
        ):
            return beats
    raise AssertionError(f"owner did not reach {at_least} updates")


def kill_and_time_recovery(endpoint: str, victim: tuple[str, int], pid: int) -> tuple[float, dict]:
    os.kill(pid, signal.SIGKILL)
    killed = time.monotonic()
    deadline = killed + 30
    while time.monotonic() < deadline:
        beats = heartbeats(endpoint, 0.5)
        hb = beats.get(victim)
        if hb is not None and hb.pid != pid:
            return time.monotonic() - killed, beats
    raise AssertionError(f"{victim} did not come back")


def test_every_role_survives_kill_9(tmp_path):
    path, endpoint = cluster_file(
        tmp_path,
        updates=100_000,
        run={"checkpoint_interval_updates": 50},
        topology={"learners": 2},
    )
    proc = launch(path)
    recoveries = {}
    try:
        beats = wait_for_updates(endpoint, 60)
        for victim in VICTIMS:
            role = victim[0]
            before = beats[("owner", 0)].counters.get("updates", -1)
            checkpoint = load_latest(tmp_path / "runs" / "c" / "checkpoints")["owner"]["version"]
            recoveries[role], beats = kill_and_time_recovery(endpoint, victim, beats[victim].pid)
            beats = wait_for_updates(endpoint, 0)
            after = beats[("owner", 0)].counters.get("updates", -1)
            # the owner restarts from its last checkpoint; everyone else leaves it untouched
            assert after >= (checkpoint if role == "owner" else before)
            beats = wait_for_updates(endpoint, after + 20)
            print(f"{role}: back in {recoveries[role]:.2f}s, updates {before:.0f} -> {after:.0f}")
        print("recovery seconds:", {k: round(v, 2) for k, v in recoveries.items()})
        assert all(v <= RECOVERY_LIMIT_S for v in recoveries.values()), recoveries
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
    log = (tmp_path / "runs" / "c" / "train.log").read_text()
    for role, index in VICTIMS:
        assert f"{role}:{index} restarted (1)" in log
