"""A run that heartbeats but does not advance: the launcher records it once, with the likely
place, and acts on it (`cluster.on_stall`); pabal-monitor shows it. Last, a stall injected by
hand into a small real cluster (a test build whose actors send to a buffer that does not exist)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from pabal.config import validate_config
from pabal.messages import Heartbeat
from pabal.rundir import Event, RunDir
from pabal.runtime.launcher import Launcher
from pabal.testing.configs import tiny_cluster
from pabal.testing.ports import free_port
from pabal.testing.processes import stop_launcher

MONITOR = [sys.executable, "-m", "pabal.cli.monitor"]
COUNTERS = {"actor": "env_steps", "buffer": "inserted", "learner": "updates", "owner": "updates"}
PROCS = [("owner", 0), ("evaluator", 0), ("buffer", 0), ("learner", 0), ("actor", 0)]


def config(tmp_path: Path, **cluster):
    data = tiny_cluster("c", "tcp/127.0.0.1:7447", 1000, cluster={"stall_timeout_s": 4, **cluster})
    return validate_config({**data, "run": {**data["run"], "dir": str(tmp_path / "runs")}})


def beats(t: float, counts: dict[str, float], pids: dict[str, int]) -> list[Heartbeat]:
    fill = {"buffer_fill": 5000.0, "buffer_capacity": 5000.0}
    return [
        Heartbeat(
            r,
            i,
            "h",
            pids.get(r, 1),
            "running",
            t,
            0,
            {COUNTERS.get(r, "x"): counts.get(r, 0.0), **fill},
        )
        for r, i in PROCS
    ]


def drive(launcher: Launcher, start: int, end: int, advancing: set[str], counts: dict) -> None:
    """Heartbeats once a second; the counters of the roles `advancing` grow."""
    for t in range(start, end + 1):
        for role in advancing:
            counts[role] = counts.get(role, 0.0) + 1
        launcher.watch.observe(beats(float(t), counts, {}), float(t))
        launcher._watch_progress(float(t))


def events(launcher: Launcher) -> list[tuple[str, dict]]:
    return [(e.kind, e.fields) for e in RunDir.read_events(launcher.run_dir.root)]


def test_a_stall_is_recorded_once_with_its_place_and_its_end(tmp_path):
    cfg = config(tmp_path)
    launcher = Launcher(cfg, "local", RunDir(tmp_path / "runs" / "c", resume=False), Path("c.yaml"))
    counts: dict[str, float] = {}
    drive(launcher, 0, 10, {"actor", "buffer", "learner", "owner"}, counts)
    drive(launcher, 11, 30, {"actor"}, counts)  # actors step; nothing else does
    drive(launcher, 31, 33, {"actor", "buffer", "learner", "owner"}, counts)
    (kind, stalled), over = events(launcher)
    assert kind == "stalled" and over == ("stall_over", {"what": "inserts, gradients, updates"})
    assert stalled == {
        "what": "inserts, gradients, updates",
        "where": "actors step, buffers receive nothing",
        "stalled_s": 4.0,
        "action": "warning only",
    }
    line = (launcher.run_dir.root / "train.log").read_text().splitlines()[0]
    assert line.endswith(
        "stalled: inserts, gradients, updates stopped advancing 4s ago while every process "
        "heartbeats; likely actors step, buffers receive nothing; warning only"
    )


def test_on_stall_restart_restarts_the_processes_on_either_side(tmp_path):
    cfg = config(tmp_path, on_stall="restart", fork_workers=False)
    launcher = Launcher(cfg, "local", RunDir(tmp_path / "runs" / "c", resume=False), Path("c.yaml"))
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    for name in ("owner:0", "buffer:0", "actor:0"):
        launcher.supervisor.add(name, sleeper, tmp_path / f"{name}.log")
    launcher.supervisor.start_all()
    try:
        counts: dict[str, float] = {}
        drive(launcher, 0, 10, {"actor", "buffer", "learner", "owner"}, counts)
        drive(launcher, 11, 15, {"actor"}, counts)
        (_, stalled), *_ = events(launcher)
        assert stalled["action"] == "restarting buffer:0, actor:0"
        stopped = {"owner:0": True, "buffer:0": False, "actor:0": False}
        deadline = time.monotonic() + 10
        while launcher.supervisor.alive() != stopped and time.monotonic() < deadline:
            time.sleep(0.02)
        assert launcher.supervisor.alive() == stopped
        happened: list[str] = []
        while happened.count("restarted") < 2 and time.monotonic() < deadline:
            happened += [e.kind for e in launcher.supervisor.poll()]
            time.sleep(0.02)
        assert happened == ["exited", "exited", "restarted", "restarted"]  # as crashed ones
    finally:
        launcher.supervisor.stop_all(timeout_s=5)


# ------------------------------------------------------------------ a real cluster
# The test build: once the trigger file exists, every actor sends its transitions to buffer 99,
# which does not exist; until then, and once it is gone again, to the buffer it chose.
STALL_BUILD = """
import os
from pabal.transport import zenoh_transport
from pabal.transport.base import Channel

_publish = zenoh_transport.ZenohTransport.publish


def publish(self, channel, message, index=None):
    if channel is Channel.TRANSITIONS and os.path.exists(os.environ["PABAL_TEST_STALL"]):
        index = 99
    _publish(self, channel, message, index)


zenoh_transport.ZenohTransport.publish = publish
"""


def updates(root: Path) -> int:
    """The run's updates as its record has them (none before metrics.csv exists)."""
    path = root / "metrics.csv"
    rows = path.read_text().splitlines()[1:] if path.exists() else []
    return max((int(r.split(",")[2]) for r in rows), default=0)


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_stall_injected_by_hand_is_reported_within_30_s(tmp_path):
    build, trigger = tmp_path / "build", tmp_path / "stall"
    build.mkdir()
    (build / "sitecustomize.py").write_text(STALL_BUILD)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    data = tiny_cluster(
        "c",
        endpoint,
        100_000,
        run={"dir": str(tmp_path / "runs"), "log_interval_updates": 20},
        buffer={"samples_per_insert": 1, "ratio_tolerance": 3200},
        cluster={"restart_backoff_s": 0.2, "stall_timeout_s": 4},
    )
    path = tmp_path / "cluster.yaml"
    path.write_text(yaml.safe_dump(data))
    env = {**os.environ, "PYTHONPATH": str(build), "PABAL_TEST_STALL": str(trigger)}
    launcher = subprocess.Popen(
        [sys.executable, "-m", "pabal.cli.launch", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    root = tmp_path / "runs" / "c"
    try:
        deadline = time.monotonic() + 90
        while updates(root) < 40 and time.monotonic() < deadline:
            assert launcher.poll() is None
            time.sleep(0.5)
        trigger.touch()
        injected = time.time()
        monitor = subprocess.Popen(
            [*MONITOR, str(path), "--once", "--json", "--wait", "9"], stdout=subprocess.PIPE
        )
        # A loaded machine may pause the tiny cluster's learners past the 4 s timeout before
        # the injection; only what is reported after it counts.
        while time.time() < injected + 30 and not stalls(root, since=injected):
            time.sleep(0.2)
        (event,) = stalls(root, since=injected)
        reported_s = event.time - injected
        assert event.fields["where"] == "actors step, buffers receive nothing", event
        assert reported_s < 30
        out, _ = monitor.communicate(timeout=60)
        snap = json.loads(out)
        assert monitor.returncode == 1 and snap["status"] == "unhealthy", snap
        assert snap["stall"]["where"] == "actors step, buffers receive nothing", snap["stall"]
        assert "inserts" in snap["stall"]["stopped"]
        trigger.unlink()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "stall_over" not in kinds(root):
            time.sleep(0.5)
        assert "stall_over" in kinds(root)
        print(f"stall reported {reported_s:.1f} s after it was injected: {event.line()}")
    finally:
        stop_launcher(launcher)
    assert "restarted" not in kinds(root)  # on_stall warn: nothing but the record


def kinds(root: Path) -> list[str]:
    return [e.kind for e in RunDir.read_events(root)]


def stalls(root: Path, since: float = 0.0) -> list[Event]:
    return [e for e in RunDir.read_events(root) if e.kind == "stalled" and e.time >= since]
