"""A veth link between network namespaces goes down for 10 s and comes back.

pabal.testing.netns's three namespaces: the leader (router, owner, evaluator, buffer, learner)
in A, actor 0 in B, actor 1 in C. Once training runs, B's link is taken down on A's side for
10 s, then up again. Nothing may restart; C's actor keeps the buffer fed meanwhile; B's actor
comes back to fresh weights and its transitions reach the buffer again; what it could not
deliver shows up in the counters; the owner keeps updating. Skipped where namespaces cannot be
made (not root, no iproute2, no kernel support). About 35 s on an idle 2-core machine.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
import yaml

from pabal.testing import netns as demo

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

OUTAGE_S = 10.0
PROCS = ("owner:0", "evaluator:0", "buffer:0", "learner:0", "actor:0", "actor:1")


class Probe:
    """The demo's probe in namespace A, its snapshots collected on a thread."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True, bufsize=1)
        self.snapshots: list[dict[str, Any]] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.snapshots.append(json.loads(line))

    def last(self) -> dict[str, Any]:
        return self.snapshots[-1] if self.snapshots else {"beats": {}, "transitions": {}}

    def wait_for(self, what: str, check, timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            snap = self.last()
            with contextlib.suppress(KeyError):
                if check(snap):
                    return snap
            time.sleep(0.2)
        raise AssertionError(f"timed out waiting for {what}; last snapshot: {self.last()}")

    def close(self, timeout: float = 0.0) -> None:
        """Once it has printed the run's last snapshot (every process stopped), or now."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=timeout)
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self._thread.join(timeout=5)


def cpu_ticks(pid: int) -> int:
    """CPU time of the process's main thread (utime + stime), in clock ticks."""
    fields = Path(f"/proc/{pid}/task/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])


def longest_stall(samples: list[tuple[float, int]]) -> float:
    """The longest time over which the CPU samples did not advance."""
    longest, since = 0.0, samples[0]
    for t, ticks in samples[1:]:
        if ticks != since[1]:
            since = (t, ticks)
        longest = max(longest, t - since[0])
    return longest


def counter(snap: dict[str, Any], proc: str, name: str) -> float:
    return snap["beats"][proc]["counters"].get(name, 0.0)


def sent(snap: dict[str, Any], actor: str) -> int:
    """Transitions from `actor` that crossed the router (seen by the probe in A)."""
    return snap["transitions"].get(actor, 0)


def lost(snap: dict[str, Any], proc: str) -> dict[str, float]:
    """Non-zero `send_failed/*`, `unrouted/*`, `gaps/*` and `dropped/*` counters of one process."""
    prefixes = ("send_failed/", "unrouted/", "gaps/", "dropped/")
    counters = snap["beats"][proc]["counters"]
    return {k: v for k, v in counters.items() if k.startswith(prefixes) and v}


@pytest.mark.timeout(180)
def test_link_down_10s_and_back(tmp_path: Path) -> None:
    ns = demo.Namespaces(uuid.uuid4().hex[:8])
    out = tmp_path / "linkdown"
    out.mkdir()
    config = out / "cluster.yaml"
    cfg = demo.cluster_config(updates=1_000_000)  # stopped by the test, not the budget
    config.write_text(yaml.safe_dump(cfg, sort_keys=False))
    try:
        ns.create()
    except demo.NetnsUnavailable as exc:
        pytest.skip(f"network namespaces unavailable: {exc}")
    hub, b_side = ns.names[0], "veth1"  # A's end of the veth pair to namespace B
    launchers: dict[str, subprocess.Popen] = {}
    probe: Probe | None = None
    try:
        launchers[demo.LEADER] = demo._start_node(ns, 0, config, out)
        endpoint = f"tcp/{ns.address(0)}:{demo.PORT}"
        probe_argv = [sys.executable, "-m", "pabal.testing.netns", "probe", "--endpoint", endpoint]
        probe = Probe(ns.exec_argv(0, [*probe_argv, "--seconds", "170"]))
        probe.wait_for("the buffer", lambda s: s["beats"]["buffer:0"]["state"] == "running", 60)
        for i, node in enumerate(demo.ACTOR_NODES, start=1):
            launchers[node] = demo._start_node(ns, i, config, out)

        def training(s: dict[str, Any]) -> bool:
            return (
                all(s["beats"][p]["state"] == "running" for p in PROCS)
                and counter(s, "owner:0", "updates") >= 50
                and all(counter(s, f"actor:{i}", "weight_version") >= 0 for i in (0, 1))
                and sent(s, "0") > 0
                and sent(s, "1") > 0
            )

        before = probe.wait_for("training with both actors", training, 60)
        pids = {p: before["beats"][p]["pid"] for p in PROCS}

        subprocess.run(["ip", "-n", hub, "link", "set", b_side, "down"], check=True)
        down_at = time.monotonic()
        down = probe.last()
        # Heartbeats cannot cross the cut link: watch B's actor from /proc instead.
        cpu: list[tuple[float, int]] = []
        while (now := time.monotonic()) < down_at + OUTAGE_S:
            cpu.append((now - down_at, cpu_ticks(pids["actor:0"])))
            time.sleep(0.25)
        during = probe.last()
        subprocess.run(["ip", "-n", hub, "link", "set", b_side, "up"], check=True)
        up_at = time.monotonic()
        print(f"link down for {up_at - down_at:.1f} s")

        def resumed(s: dict[str, Any]) -> bool:
            return (
                s["beats"]["actor:0"]["uptime"] > during["beats"]["actor:0"]["uptime"]
                and counter(s, "actor:0", "weight_version")
                > counter(during, "actor:0", "weight_version")
                and sent(s, "0") > sent(during, "0")
            )

        back = probe.wait_for("actor 0 back", resumed, 40)
        back_s = time.monotonic() - up_at
        time.sleep(5)  # let both actors and the learner run together again
        after = probe.last()
        running = {node: p.poll() is None for node, p in launchers.items()}
    finally:
        # Actor nodes first, so that their last chunks reach a leader that still listens;
        # then the leader, whose owner writes the final checkpoint.
        for group in ([p for n, p in launchers.items() if n != demo.LEADER], launchers.values()):
            for p in group:
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in group:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=30)
        if probe is not None:
            probe.close(timeout=20)
        for p in launchers.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        ns.destroy()

    end = probe.last()  # every process stopped, each actor's last chunk flushed
    phases = {
        "before": before,
        "down": down,
        "during": during,
        "back": back,
        "after": after,
        "end": end,
    }
    for name, s in phases.items():
        row = {
            "t": s.get("t"),
            "owner": counter(s, "owner:0", "updates"),
            "inserted": counter(s, "buffer:0", "inserted"),
            "a0 steps": counter(s, "actor:0", "env_steps"),
            "a0 version": counter(s, "actor:0", "weight_version"),
            "a1 steps": counter(s, "actor:1", "env_steps"),
            "a1 version": counter(s, "actor:1", "weight_version"),
            "sent a0": sent(s, "0"),
            "sent a1": sent(s, "1"),
        }
        print(name, row)
    print(f"actor 0 back {back_s:.1f} s after the link")
    stall = longest_stall(cpu)
    print(f"actor 0 main thread without CPU for {stall:.1f} s of the outage")
    for label, (a, z) in {"across the outage": (down, back), "after it": (back, after)}.items():
        beat_a, beat_z = a["beats"]["actor:0"], z["beats"]["actor:0"]
        steps = beat_z["counters"]["env_steps"] - beat_a["counters"]["env_steps"]
        print(f"actor 0 env steps/s {label}: {steps / (beat_z['uptime'] - beat_a['uptime']):.0f}")
    for proc in PROCS:
        print(proc, "lost:", lost(after, proc))

    # Nobody restarted and no launcher exited.
    assert all(running.values()), running
    assert {p: after["beats"][p]["pid"] for p in PROCS} == pids
    assert all(after["beats"][p]["state"] == "running" for p in PROCS)
    for node in launchers:
        log = (out / node / demo.RUN_NAME / "train.log").read_text()
        assert "exited with" not in log and "restarted" not in log, (node, log)
    # B's actor may block in a put while Zenoh's queue to the router is full, until Zenoh
    # closes the link (transport/link/tx/queue/congestion_control/block/wait_before_close,
    # 5 s); then it runs on, cut off, until the link returns: no stall of the whole outage.
    assert stall <= 7.5, cpu
    # During the outage C's actor kept feeding the buffer and the owner kept updating.
    assert sent(during, "1") > sent(down, "1")
    assert counter(during, "buffer:0", "inserted") > counter(down, "buffer:0", "inserted")
    assert counter(during, "owner:0", "updates") > counter(down, "owner:0", "updates")
    # After it, B's actor follows the weights again and its transitions reach the buffer:
    # the buffer stored more than C's actor stepped in the same time.
    assert counter(after, "actor:0", "weight_version") > counter(back, "actor:0", "weight_version")
    assert sent(after, "0") > sent(back, "0")
    stored = counter(after, "buffer:0", "inserted") - counter(back, "buffer:0", "inserted")
    assert stored > counter(after, "actor:1", "env_steps") - counter(back, "actor:1", "env_steps")
    assert counter(after, "owner:0", "updates") > counter(back, "owner:0", "updates")
    # What B's actor could not deliver is counted. Transitions it stepped that never reached
    # namespace A come in whole chunks (32 steps, or an episode's last 18 of 50), and the
    # buffer counts each missing chunk as a sequence gap; the actor counts those it put while
    # its session to the router was gone (the rest were lost in Zenoh's queue when the link
    # closed, or nothing was lost at all when the session outlived the outage).
    assert all(end["beats"][p]["state"] == "stopped" for p in PROCS), end["beats"]
    missing = {a: counter(end, f"actor:{a}", "env_steps") - sent(end, a) for a in ("0", "1")}
    gaps = counter(end, "buffer:0", "gaps/transitions")
    unrouted = counter(end, "actor:0", "unrouted/transitions")
    print(
        f"never reached A: {missing} transitions; buffer gaps {gaps:.0f} chunks; "
        f"actor 0 unrouted {unrouted:.0f} chunks"
    )
    assert missing["1"] == 0 and counter(end, "actor:1", "unrouted/transitions") == 0
    assert 18 * gaps <= missing["0"] <= 32 * gaps, (missing, gaps)
    assert unrouted <= gaps
