"""A real cluster of processes over Zenoh on loopback, started by pabal-launch."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from pabal.checkpoint import load_latest
from pabal.cli.launch import main as launch_main
from pabal.messages import Heartbeat
from pabal.testing.configs import tiny_cluster
from pabal.testing.ports import free_port
from pabal.testing.tensorboard import mismatches
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]


def cluster_file(tmp_path: Path, updates: int, **extra) -> tuple[Path, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = tiny_cluster(
        "c",
        endpoint,
        updates,
        run={"dir": str(tmp_path / "runs")},
        buffer={"samples_per_insert": None},
        cluster={"restart_backoff_s": 0.2},
    )
    for key, value in extra.items():
        cfg[key] = {**cfg.get(key, {}), **value}
    path = tmp_path / "cluster.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path, endpoint


def launch(path: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "pabal.cli.launch", str(path), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def heartbeats(endpoint: str, seconds: float = 2.5) -> dict[tuple[str, int], Heartbeat]:
    t = ZenohTransport(session_config("client", connect=[endpoint]), run="c", sender="probe")
    sub = t.subscribe_key(keys.all_heartbeats("c"), Channel.HEARTBEAT)
    time.sleep(seconds)
    latest = {(hb.role, hb.index): hb for hb in sub.drain()}
    t.close()
    return latest


def test_cluster_trains_to_budget_and_checkpoints(tmp_path):
    path, _ = cluster_file(tmp_path, updates=300)
    proc = launch(path)
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out
    last = out.strip().splitlines()[-1]  # stdout is a pipe, not a terminal
    assert last.startswith("stopped; final eval score ") and "; best " in last, last
    root = tmp_path / "runs" / "c"
    state = load_latest(root / "checkpoints")
    assert state["owner"]["version"] >= 300
    assert all(torch.isfinite(w).all() for w in state["owner"]["weights"].values())
    metrics = (root / "metrics.csv").read_text()
    assert "actor/episode_return" in metrics and "eval/score" in metrics
    assert "learner/critic_loss" in metrics
    assert mismatches(root) == []  # TensorBoard holds what metrics.csv holds
    for name in ("owner-0", "actor-0", "buffer-0", "evaluator-0", "router"):
        assert (root / "logs" / f"{name}.log").exists()
    assert not (root / "logs" / "learner-0.log").exists()  # it runs in the owner's process
    assert metric_names(root) == metric_names(single_run(path, tmp_path / "runs"))


def single_run(cluster_path: Path, runs: Path) -> Path:
    """The same config trained in single mode, as run `s`."""
    data = yaml.safe_load(cluster_path.read_text())
    data.pop("cluster")
    single = {**data, "mode": "single", "run": {**data["run"], "name": "s"}}
    path = cluster_path.with_name("single.yaml")
    path.write_text(yaml.safe_dump(single))
    assert launch_main([str(path)]) == 0
    return runs / "s"


def metric_names(root: Path) -> set[str]:
    with open(root / "metrics.csv") as f:
        return {row["name"] for row in csv.DictReader(f)}


def test_killed_actor_is_restarted_and_run_completes(tmp_path):
    path, endpoint = cluster_file(tmp_path, updates=100_000)
    proc = launch(path)
    try:
        deadline = time.monotonic() + 90
        beats: dict = {}
        while time.monotonic() < deadline:
            beats = heartbeats(endpoint, 1.5)
            if beats.get(("owner", 0)) and beats[("owner", 0)].counters.get("updates", -1) > 20:
                break
        assert beats[("learner", 0)].pid == beats[("owner", 0)].pid  # hosted by the owner
        actor = beats[("actor", 0)]
        os.kill(actor.pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            beats = heartbeats(endpoint, 1.5)
            hb = beats.get(("actor", 0))
            if hb is not None and hb.pid != actor.pid:
                break
        assert hb.pid != actor.pid and hb.restarts == 1
        updates_before = beats[("owner", 0)].counters.get("updates", -1)
        time.sleep(3)
        assert heartbeats(endpoint, 1.5)[("owner", 0)].counters.get("updates", -1) > updates_before
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    log = (tmp_path / "runs" / "c" / "train.log").read_text()
    assert "actor:0 exited with -9" in log and "actor:0 restarted (1)" in log


def test_resume_continues_from_checkpoint(tmp_path):
    path, _ = cluster_file(tmp_path, updates=200)
    first = launch(path)
    out, _ = first.communicate(timeout=240)
    assert first.returncode == 0, out
    root = tmp_path / "runs" / "c"
    done = load_latest(root / "checkpoints")["owner"]["version"]
    (root / "checkpoints" / "latest.json").write_text('{"file": "x"')  # a crash mid-write
    again = launch(path, "--resume", "--set", "budget.updates=400")
    out, _ = again.communicate(timeout=240)
    assert again.returncode == 0, out
    assert f"resuming from ckpt-{done:010d}.pt (updates {done:,}): latest.json is not valid" in out
    state = load_latest(root / "checkpoints")
    assert state["owner"]["version"] >= 400
    owner_log = (root / "logs" / "owner-0.log").read_text()
    assert f"resumed from checkpoint at version {done}" in owner_log


def test_env_kwargs_the_env_rejects_stop_the_cluster_at_once_with_exit_2(tmp_path):
    path, _ = cluster_file(tmp_path, updates=10)
    proc = launch(path, "--set", "env.kwargs.foo=1")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2, out
    assert "cannot run: pabal worker: error: env.kwargs: Pendulum-v1 rejects them" in out
    assert "Traceback" not in out


def test_port_in_use_is_a_clear_error(tmp_path):
    import socket

    path, endpoint = cluster_file(tmp_path, updates=10)
    port = int(endpoint.rsplit(":", 1)[1])
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        proc = launch(path)
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "cluster.listen" in out and "Traceback" not in out


def test_unknown_node_is_a_clear_error(tmp_path):
    path, _ = cluster_file(tmp_path, updates=10)
    proc = launch(path, "--node", "nope")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "--node" in out


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_for_processes(endpoint: str, n: int, timeout: float = 90.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        beats = heartbeats(endpoint, 1.5)
        if len(beats) == n and all(hb.state == "running" for hb in beats.values()):
            return beats
    raise AssertionError("cluster did not come up")


def test_repeated_signals_still_stop_cleanly(tmp_path):
    path, endpoint = cluster_file(tmp_path, updates=100_000)
    proc = launch(path)
    beats = wait_for_processes(endpoint, 5)
    for _ in range(3):  # an impatient user: Ctrl-C, Ctrl-C, Ctrl-C
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, out
    assert not any(alive(hb.pid) for hb in beats.values())


def test_workers_leave_when_the_launcher_is_killed(tmp_path):
    path, endpoint = cluster_file(tmp_path, updates=100_000)
    proc = launch(path)
    beats = wait_for_processes(endpoint, 5)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 60
    while any(alive(hb.pid) for hb in beats.values()) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not any(alive(hb.pid) for hb in beats.values())
    # the owner left through its finish, which writes a checkpoint (none exists before)
    state = load_latest(tmp_path / "runs" / "c" / "checkpoints")
    assert state["owner"]["version"] >= 0
