"""The live monitor over real Zenoh: no router, a router carrying another run, and a cluster."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from runtime.test_cluster import cluster_file, launch

from pabal.cli.monitor import EXIT_NO_CLUSTER, EXIT_OK, EXIT_UNHEALTHY
from pabal.messages import Heartbeat
from pabal.testing.ports import free_port
from pabal.testing.processes import stop_launcher
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config

pytestmark = pytest.mark.zenoh
MONITOR = [sys.executable, "-m", "pabal.cli.monitor"]


def once(*args: str, timeout: float = 90) -> tuple[int, dict]:
    """One `pabal-monitor --once --json`. The timeout is generous: on a loaded 2-core machine
    a Zenoh handshake alone has taken 3 s, and the call makes up to two."""
    proc = subprocess.run(
        [*MONITOR, *args, "--once", "--json"], capture_output=True, text=True, timeout=timeout
    )
    assert proc.stderr == "", proc.stderr
    return proc.returncode, json.loads(proc.stdout)


def test_no_router_is_reported_with_exit_3():
    start = time.monotonic()
    code, snap = once("--connect", f"tcp/127.0.0.1:{free_port()}", "--run", "c", "--wait", "1")
    assert code == EXIT_NO_CLUSTER and snap["status"] == "no-cluster"
    assert snap["link"]["connected"] is False
    assert "No Zenoh router reachable" in snap["message"]
    assert time.monotonic() - start < 15


def test_wrong_run_id_names_the_runs_heard_and_monitor_publishes_nothing():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(session_config("router", listen=[endpoint]))
    heard: list[str] = []
    probe = router.declare_subscriber("**", lambda s: heard.append(str(s.key_expr)))
    other = ZenohTransport(session_config("client", connect=[endpoint]), run="other", sender="a")
    stop = threading.Event()

    def beat() -> None:
        hb = Heartbeat("actor", 0, "h", 1, "running", 1.0, 0, {"env_steps": 1.0})
        while not stop.wait(0.2):
            other.publish_key(keys.heartbeat("other", "actor", 0), Channel.HEARTBEAT, hb)

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        code, snap = once("--connect", endpoint, "--run", "c", "--wait", "2")
    finally:
        stop.set()
        thread.join()
        other.close()
        probe.undeclare()
        router.close()
    assert code == EXIT_NO_CLUSTER and snap["link"]["connected"] is True
    assert snap["link"]["runs_heard"] == ["other"]
    assert "run 'c'" in snap["message"] and "other" in snap["message"]
    assert heard and all(k == "pabal/other/heartbeat/actor/0" for k in heard)


# ------------------------------------------------------------------------ a real cluster
def processes(snap: dict) -> dict[str, dict]:
    return {p["name"]: p for p in snap["processes"]}


def wait_all_alive(config: Path, deadline_s: float) -> dict:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        code, snap = once(str(config))
        procs = processes(snap)
        owner = procs.get("owner:0", {}).get("counters", {})
        if code == EXIT_OK and owner.get("updates", 0) > 0:
            return snap
    raise AssertionError(f"cluster never all alive: {snap}")


def stream(config: Path) -> tuple[subprocess.Popen, queue.Queue]:
    """`pabal-monitor CONFIG --json`: one snapshot per line, read on a thread."""
    proc = subprocess.Popen(
        [*MONITOR, str(config), "--json", "--interval", "0.5"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    lines: queue.Queue = queue.Queue()

    def read() -> None:
        for line in proc.stdout:
            lines.put(json.loads(line))

    threading.Thread(target=read, daemon=True).start()
    return proc, lines


def next_matching(lines: queue.Queue, test, seconds: float) -> dict:
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        try:
            snap = lines.get(timeout=left)
        except queue.Empty:
            break
        if test(snap):
            return snap
    raise AssertionError(f"no snapshot matched within {seconds} s")


@pytest.mark.slow
def test_cluster_alive_advancing_then_killed_process_dead_then_restarted(tmp_path):
    # A long backoff, so the killed actor is seen dead before its restart.
    path, _ = cluster_file(tmp_path, updates=1_000_000, cluster={"restart_backoff_s": 12.0})
    launcher = launch(path)
    watcher = None
    try:
        first = wait_all_alive(path, deadline_s=60)
        names = set(processes(first))
        assert names == {"owner:0", "evaluator:0", "buffer:0", "learner:0", "actor:0"}
        code, second = once(str(path))
        assert code == EXIT_OK
        a, b = processes(first), processes(second)
        assert all(p["state"] == "alive" and p["expected"] for p in b.values())
        assert b["owner:0"]["counters"]["updates"] > a["owner:0"]["counters"]["updates"]
        assert b["actor:0"]["counters"]["env_steps"] > a["actor:0"]["counters"]["env_steps"]
        assert b["buffer:0"]["counters"]["inserted"] > a["buffer:0"]["counters"]["inserted"]
        assert b["actor:0"]["rates"]["env_steps"] > 0 and b["owner:0"]["rates"]["updates"] > 0
        assert second["totals"]["env_steps"] >= b["actor:0"]["counters"]["env_steps"]

        watcher, lines = stream(path)
        next_matching(lines, lambda s: s["status"] == "ok", 20)
        victim = b["actor:0"]["pid"]
        os.kill(victim, signal.SIGKILL)
        killed = time.monotonic()
        dead = next_matching(lines, lambda s: processes(s)["actor:0"]["state"] == "dead", 15)
        assert dead["status"] == "unhealthy" and processes(dead)["owner:0"]["state"] == "alive"
        assert time.monotonic() - killed < 10  # dead after heartbeat_timeout_s (5 s)
        code, snap = once(str(path), "--wait", "1.5")
        assert code == EXIT_UNHEALTHY and processes(snap)["actor:0"]["state"] == "missing"

        def restarted(s: dict) -> bool:
            actor = processes(s)["actor:0"]
            return actor["state"] == "alive" and actor["pid"] != victim

        back = next_matching(lines, restarted, 45)
        assert processes(back)["actor:0"]["restarts"] == 1
    finally:
        if watcher is not None:
            watcher.terminate()
            watcher.wait(10)
        stop_launcher(launcher)
