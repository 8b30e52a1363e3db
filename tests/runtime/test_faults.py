"""Fault injection: kill -9 or stop (SIGSTOP: alive, silent) each kind of process of a running
cluster; each comes back, and a hung owner does not keep the run from its budget."""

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
# A stopped process is killed once silent this long (the smallest the config allows).
HEARTBEAT_TIMEOUT_S = 2.0
# One process of each kind. Learner 0 runs in the owner's process, so learner 1 is the learner
# process of its own; 6 roles heartbeat.
VICTIMS = [("actor", 0), ("buffer", 0), ("learner", 1), ("evaluator", 0), ("owner", 0)]
ROLES = 6


def wait_for_updates(
    endpoint: str, at_least: float, timeout: float = 90.0, roles: int = ROLES
) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        beats = heartbeats(endpoint, 1.2)
        owner = beats.get(("owner", 0))
        if (
            owner is not None
            and owner.counters.get("updates", -1) >= at_least
            and len(beats) == roles
        ):
            return beats
    raise AssertionError(f"owner did not reach {at_least} updates")


def fault_and_time_recovery(
    endpoint: str, victim: tuple[str, int], pid: int, fault: signal.Signals
) -> tuple[float, dict]:
    os.kill(pid, fault)
    killed = time.monotonic()
    deadline = killed + 30
    while time.monotonic() < deadline:
        beats = heartbeats(endpoint, 0.5)
        hb = beats.get(victim)
        if hb is not None and hb.pid != pid:
            return time.monotonic() - killed, beats
    raise AssertionError(f"{victim} did not come back")


@pytest.mark.parametrize("fault", [signal.SIGKILL, signal.SIGSTOP], ids=["kill-9", "hang"])
def test_every_role_survives(tmp_path, fault):
    path, endpoint = cluster_file(
        tmp_path,
        updates=100_000,
        run={"checkpoint_interval_updates": 50},
        topology={"learners": 2},
        cluster={"heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S},
    )
    limit = RECOVERY_LIMIT_S + (HEARTBEAT_TIMEOUT_S if fault == signal.SIGSTOP else 0.0)
    proc = launch(path)
    recoveries = {}
    try:
        beats = wait_for_updates(endpoint, 60)
        for victim in VICTIMS:
            role = victim[0]
            before = beats[("owner", 0)].counters.get("updates", -1)
            checkpoint = load_latest(tmp_path / "runs" / "c" / "checkpoints")["owner"]["version"]
            pid = beats[victim].pid
            recoveries[role], beats = fault_and_time_recovery(endpoint, victim, pid, fault)
            beats = wait_for_updates(endpoint, 0)
            after = beats[("owner", 0)].counters.get("updates", -1)
            # the owner restarts from its last checkpoint; everyone else leaves it untouched
            assert after >= (checkpoint if role == "owner" else before)
            beats = wait_for_updates(endpoint, after + 20)
            print(f"{role}: back in {recoveries[role]:.2f}s, updates {before:.0f} -> {after:.0f}")
        print("recovery seconds:", {k: round(v, 2) for k, v in recoveries.items()})
        assert all(v <= limit for v in recoveries.values()), recoveries
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=120)
    log = (tmp_path / "runs" / "c" / "train.log").read_text()
    for role, index in VICTIMS:
        assert f"{role}:{index} restarted (1)" in log
        hung = f"{role}:{index} sent no heartbeat for"
        assert (hung in log) == (fault == signal.SIGSTOP)


def test_a_hung_owner_is_replaced_and_the_run_reaches_its_budget(tmp_path):
    # A budget far beyond the 60 updates the hang waits for: seeing all five roles' heartbeats
    # can take a few probes, and the owner must still be running when it is stopped.
    path, endpoint = cluster_file(
        tmp_path, updates=3000, cluster={"heartbeat_timeout_s": HEARTBEAT_TIMEOUT_S}
    )
    proc = launch(path)
    try:
        beats = wait_for_updates(endpoint, 60, roles=5)
        os.kill(beats[("owner", 0)].pid, signal.SIGSTOP)
        out, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    root = tmp_path / "runs" / "c"
    log = (root / "train.log").read_text()
    assert "owner:0 sent no heartbeat for" in log and "owner:0 restarted (1)" in log
    assert "budget reached" in log
    assert load_latest(root / "checkpoints")["owner"]["version"] >= 3000
