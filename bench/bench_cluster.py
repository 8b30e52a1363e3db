"""Distributed-runtime benchmarks: overhead against single-process mode, scaling, wire costs.

    python bench/bench_cluster.py overhead [--seconds 60] [--cpus 0]   1/1/1 vs single-process
    python bench/bench_cluster.py scaling  [--seconds 40]   1, 2, 4, 6 actors and learners
    python bench/bench_cluster.py wire                      message sizes, codec cost, latency

Throughput is read from the processes' own counters (heartbeats) over a window that starts once
learning runs, so start-up is excluded. All runs use Pendulum-v1 with the paper's 5 x 256 GELU
networks, batch 256, one torch thread per process. Figures on this shared 2-core machine are
noisy: compare ratios within one invocation.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
import zenoh
from rich.console import Console
from rich.table import Table

from pabal.config import placement, processes, validate_config
from pabal.messages import Gradients, TransitionChunk, WeightsMessage
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer
from pabal.testing.ports import free_port
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config
from pabal.wire import decode, encode

RUN = "bench"
console = Console()


def base_config(root: Path, actors: int, buffers: int, learners: int, port: int) -> dict:
    return {
        "mode": "cluster",
        "run": {
            "name": RUN,
            "dir": str(root),
            "progress": False,
            "checkpoint_interval_updates": 10**6,
            "log_interval_updates": 10**6,
        },
        "env": {"id": "Pendulum-v1", "max_episode_steps": 200},
        "buffer": {"capacity": 200_000, "min_fill": 2000, "warmup_steps": 2000},
        "topology": {"actors": actors, "buffers": buffers, "learners": learners},
        "eval": {"interval_updates": 10**6},
        "budget": {"updates": 10**7},
        "cluster": {"listen": [f"tcp/127.0.0.1:{port}"]},
    }


def sample_counters(
    endpoint: str, seconds: float, need: tuple[tuple[str, int], ...] = (("owner", 0),)
) -> dict[tuple[str, int], dict[str, float]]:
    """The newest counters of every process heard within `seconds` (longer until `need` is)."""
    t = ZenohTransport(session_config("client", connect=[endpoint]), run=RUN, sender="bench")
    sub = t.subscribe_key(keys.all_heartbeats(RUN), Channel.HEARTBEAT)
    latest: dict[tuple[str, int], dict[str, float]] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline or not all(k in latest for k in need):
        time.sleep(0.2)
        for hb in sub.drain():
            if hb.state == "running":
                latest[(hb.role, hb.index)] = {**hb.counters, "pid": hb.pid}
        if time.monotonic() > deadline + 30:
            raise RuntimeError(f"no heartbeat from {need} within {seconds + 30:.0f}s")
    t.close()
    return latest


def cluster_rates(
    actors: int, buffers: int, learners: int, seconds: float, ratio: bool = True
) -> tuple[float, float]:
    """(env steps/s, updates/s) of a running cluster, measured after learning starts."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cluster.yaml"
        cfg = base_config(Path(tmp), actors, buffers, learners, port)
        if not ratio:  # let actors and learners run free, to see each side's capacity
            cfg["buffer"]["samples_per_insert"] = None
        path.write_text(yaml.safe_dump(cfg))
        proc = subprocess.Popen(
            [sys.executable, "-m", "pabal.cli.launch", str(path)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            while True:  # wait for learning to start
                first = sample_counters(endpoint, 2.0)
                if first.get(("owner", 0), {}).get("updates", 0) > 50:
                    break
            t0 = time.monotonic()
            time.sleep(seconds)
            last = sample_counters(endpoint, 2.0)
            dt = time.monotonic() - t0 + 2.0
        finally:
            proc.send_signal(2)
            proc.wait(120)
    steps = sum(
        last[k]["env_steps"] - first.get(k, {}).get("env_steps", 0) for k in last if k[0] == "actor"
    )
    updates = last[("owner", 0)]["updates"] - first[("owner", 0)]["updates"]
    return steps / dt, updates / dt


def single_rates(seconds: float, extra: dict | None = None) -> tuple[float, float]:
    """The same work in single-process mode (one actor, buffer, learner in one loop); `extra`:
    config sections to merge in."""
    with tempfile.TemporaryDirectory() as tmp:
        data = base_config(Path(tmp), 1, 1, 1, 0)
        for key, value in (extra or {}).items():
            data[key] = {**data.get(key, {}), **value}
        data["mode"] = "single"
        data.pop("cluster")
        cfg = validate_config(data)
        trainer = SingleProcessTrainer(cfg, RunDir(Path(tmp) / RUN, resume=False))
        while trainer.owner.version < 50:
            trainer.step()
        steps0, updates0, t0 = trainer.actor.env_steps, trainer.owner.version, time.monotonic()
        while time.monotonic() - t0 < seconds:
            trainer.step()
        dt = time.monotonic() - t0
        rates = (trainer.actor.env_steps - steps0) / dt, (trainer.owner.version - updates0) / dt
        trainer.close()
    return rates


def overhead(seconds: float) -> None:
    single = single_rates(seconds)
    cluster = cluster_rates(1, 1, 1, seconds)
    table = Table(title="1 actor / 1 buffer / 1 learner against single-process mode")
    for col in ("mode", "env steps/s", "updates/s"):
        table.add_column(col, justify="right")
    table.add_row("single-process", f"{single[0]:.1f}", f"{single[1]:.1f}")
    table.add_row("cluster 1/1/1", f"{cluster[0]:.1f}", f"{cluster[1]:.1f}")
    table.add_row(
        "cluster / single", f"{cluster[0] / single[0]:.2f}", f"{cluster[1] / single[1]:.2f}"
    )
    console.print(table)


def scaling(seconds: float) -> None:
    table = Table(title="aggregate throughput, replay-ratio limiter off (actors = learners)")
    for col in ("actors", "buffers", "learners", "processes", "env steps/s", "updates/s"):
        table.add_column(col, justify="right")
    for n, buffers in ((1, 1), (2, 2), (4, 4), (6, 4)):
        steps, updates = cluster_rates(n, buffers, n, seconds, ratio=False)
        cfg = validate_config(base_config(Path("."), n, buffers, n, 0))
        count = sum(len(processes(placed)) for placed in placement(cfg).values())
        row = [str(n), str(buffers), str(n), str(count), f"{steps:.1f}", f"{updates:.1f}"]
        table.add_row(*row)
    console.print(table)


def wire() -> None:
    import torch

    from pabal.algo.dsac import DSACModel
    from pabal.config import AlgoConfig

    model = DSACModel(56, torch.tensor([-3.0, -0.7]), torch.tensor([3.0, 0.7]), AlgoConfig())
    w = {g: t.numpy() for g, t in model.weights().items()}
    grad = Gradients(
        0, 0, 0, 0, 256, w["critic"], w["policy"], w["log_alpha"], w["mean_std"], {"a": 1.0}
    )
    obs = np.zeros((32, 56), np.float32)
    flags = np.zeros(32, np.uint8)
    chunk = TransitionChunk(
        0, obs, np.zeros((32, 2), np.float32), np.zeros(32, np.float32), obs, flags, flags
    )
    cases = {
        "gradients (critic+policy)": grad,
        "weights, all groups": WeightsMessage(0, 1, w),
        "weights, policy only": WeightsMessage(0, 1, {"policy": w["policy"]}),
        "transitions, 32 x 56-dim": chunk,
    }
    table = Table(title="message sizes and msgpack codec cost (merge-env nets, 5 x 256)")
    for col in ("message", "bytes", "encode ms", "decode+validate ms"):
        table.add_column(col, justify="right")
    for label, msg in cases.items():
        data = encode(msg, RUN, "x", 0)
        enc = _time(lambda m=msg: encode(m, RUN, "x", 0))
        dec = _time(lambda d=data, m=msg: decode(d, type(m), RUN))
        table.add_row(label, f"{len(data):,}", f"{enc * 1e3:.3f}", f"{dec * 1e3:.3f}")
    console.print(table)
    latency_table(w)


def _time(fn, n: int = 30) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def latency_table(w: dict[str, np.ndarray]) -> None:
    """Publish weights through a router to a subscriber session; time put -> decoded."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(session_config("router", listen=[endpoint]))
    pub = ZenohTransport(session_config("client", connect=[endpoint]), run=RUN, sender="owner")
    sub_t = ZenohTransport(session_config("client", connect=[endpoint]), run=RUN, sender="learner")
    table = Table(title="weight broadcast latency, publish -> decoded in another session")
    for col in ("message", "p50 ms", "p99 ms"):
        table.add_column(col, justify="right")
    for label, groups, channel in (
        ("all groups", w, Channel.WEIGHTS),
        ("policy only", {"policy": w["policy"]}, Channel.POLICY),
    ):
        sub = sub_t.subscribe(channel)
        time.sleep(0.5)
        samples = []
        for version in range(200):
            t0 = time.perf_counter()
            pub.publish(channel, WeightsMessage(0, version, groups))
            while not sub.drain():
                time.sleep(0.0001)
            samples.append(time.perf_counter() - t0)
        q = statistics.quantiles(samples, n=100)
        table.add_row(label, f"{q[49] * 1e3:.2f}", f"{q[98] * 1e3:.2f}")
    console.print(table)
    pub.close()
    sub_t.close()
    router.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("which", choices=["overhead", "scaling", "wire"])
    parser.add_argument("--seconds", type=float, default=40.0)
    parser.add_argument(
        "--cpus",
        type=lambda v: {int(c) for c in v.split(",")},
        help="pin this script and every process it starts to these CPUs, e.g. 0 (one core: "
        "the cluster then pays its messaging cost instead of gaining a second core)",
    )
    args = parser.parse_args()
    if args.cpus:
        os.sched_setaffinity(0, args.cpus)  # inherited by every child process
    {
        "overhead": lambda: overhead(args.seconds),
        "scaling": lambda: scaling(args.seconds),
        "wire": wire,
    }[args.which]()


if __name__ == "__main__":
    main()
