"""What more learners buy: updates/s of each topology and exchange, beside single mode and the
bare update loop, all measured in this one invocation.

    python bench/bench_scaling.py [--seconds 15] [--batch 256] [--device cpu|cuda]
                                  [--topologies single,1/1/1,1/1/2,2/2/4,6/4/6]
                                  [--exchanges allreduce,sync]

Pendulum-v1 with the paper's 5 x 256 GELU networks, one torch thread per process, the
replay-ratio limiter at its default. For each run: updates/s and env steps/s over a window
that starts once learning runs (start-up excluded), the stale share (gradients the owner
dropped as computed on old weights, over all it received), bytes per update of the owner's
process and of the busiest learner process (Zenoh messages both ways, plus a learner's share of
the ring all-reduce), and the efficiency: updates/s / (cores used x the bare loop's updates/s),
where the bare loop is one thread doing DSAC updates on a fixed batch in this process, with no
runtime at all. On a machine with more cores than 6 learners use, topologies with more learners
are added. Compare ratios within one invocation: absolute rates depend on the CPU and its load.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import yaml
from bench_cluster import RUN, base_config, sample_counters
from rich.console import Console
from rich.table import Table

from pabal.config import placement, processes, validate_config
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer
from pabal.testing.ports import free_port

console = Console()
DEFAULT_TOPOLOGIES = "single,1/1/1,1/1/2,2/2/4,6/4/6"


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def bare_rate(batch: int, device: str, seconds: float = 5.0) -> float:
    """Updates/s of DSAC on a fixed batch, one thread, no runtime: the compute alone."""
    from bench_learner import ACT, HIGH, LOW, OBS

    from pabal.algo.dsac import DSACModel, DSACOptimizer, compute_gradients
    from pabal.config import AlgoConfig
    from pabal.messages import Batch

    torch.set_num_threads(1)
    dev = torch.device(device)
    model = DSACModel(OBS, LOW, HIGH, AlgoConfig()).to(dev)
    opt = DSACOptimizer(model, total_updates=10**6)
    b = Batch(
        torch.randn(batch, OBS, device=dev),
        torch.rand(batch, ACT, device=dev) * 2 - 1,
        torch.randn(batch, device=dev),
        torch.randn(batch, OBS, device=dev),
        torch.zeros(batch, device=dev),
    )
    gen = torch.Generator(device=dev).manual_seed(0)
    for _ in range(5):
        opt.apply(compute_gradients(model, b, gen))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        opt.apply(compute_gradients(model, b, gen))
        n += 1
    return n / (time.perf_counter() - t0)


def config(root: Path, topology: str, exchange: str, batch: int, device: str, port: int) -> dict:
    actors, buffers, learners = (int(x) for x in topology.split("/"))
    data = base_config(root, actors, buffers, learners, port)
    data["algo"] = {"batch_size": batch}
    data["run"]["device"] = device
    data["owner"] = {"combine": exchange}
    return data


def run_single(batch: int, device: str, seconds: float) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        data = config(Path(tmp), "1/1/1", "sync", batch, device, 0)
        data["mode"] = "single"
        data.pop("cluster")
        trainer = SingleProcessTrainer(validate_config(data), RunDir(Path(tmp) / RUN, False))
        while trainer.owner.version < 50:
            trainer.step()
        steps0, updates0, t0 = trainer.actor.env_steps, trainer.owner.version, time.monotonic()
        while time.monotonic() - t0 < seconds:
            trainer.step()
        dt = time.monotonic() - t0
        out = {
            "env_steps/s": (trainer.actor.env_steps - steps0) / dt,
            "updates/s": (trainer.owner.version - updates0) / dt,
            "processes": 1,
        }
        trainer.close()
    return out


def run_cluster(
    topology: str, exchange: str, batch: int, device: str, seconds: float
) -> dict[str, float]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        data = config(Path(tmp), topology, exchange, batch, device, port)
        path = Path(tmp) / "cluster.yaml"
        path.write_text(yaml.safe_dump(data))
        cfg = validate_config(data)
        count = sum(len(processes(p)) for p in placement(cfg).values())
        proc = subprocess.Popen(
            [sys.executable, "-m", "pabal.cli.launch", str(path)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            while True:  # learning runs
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
    return rates(first, last, dt) | {"processes": count}


def rates(first: dict, last: dict, dt: float) -> dict[str, float]:
    def delta(key: tuple[str, int], name: str) -> float:
        return last.get(key, {}).get(name, 0.0) - first.get(key, {}).get(name, 0.0)

    owner = ("owner", 0)
    updates = delta(owner, "updates")
    steps = sum(delta(k, "env_steps") for k in last if k[0] == "actor")
    dropped = delta(owner, "stale_dropped")
    learners = [k for k in last if k[0] == "learner" and k[1] > 0]
    per_learner = [
        delta(k, "bytes_out") + delta(k, "bytes_in") + delta(k, "collective_bytes")
        for k in learners
    ]
    owner_bytes = delta(owner, "bytes_out") + delta(owner, "bytes_in")
    owner_bytes += delta(("learner", 0), "collective_bytes")  # learner 0 is in its process
    return {
        "env_steps/s": steps / dt,
        "updates/s": updates / dt,
        "stale": dropped / max(updates + dropped, 1),
        "owner B/update": owner_bytes / max(updates, 1),
        "learner B/update": max(per_learner, default=0.0) / max(updates, 1),
    }


def topologies(requested: str) -> list[str]:
    out = requested.split(",")
    cores = os.cpu_count() or 1
    if requested == DEFAULT_TOPOLOGIES and cores > 6:  # more learners where cores allow
        out += [f"{min(cores // 2, 16)}/4/{n}" for n in (cores // 2, cores) if n > 6]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--topologies", default=DEFAULT_TOPOLOGIES)
    parser.add_argument("--exchanges", default="allreduce,sync")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    started = time.monotonic()
    bare = bare_rate(args.batch, args.device)
    table = Table(
        title=f"batch {args.batch}, {args.device}, {cpu_name()}, {cores} cores; "
        f"bare loop {bare:.1f} updates/s on one thread"
    )
    cols = ("topology", "exchange", "processes", "updates/s", "env steps/s", "stale")
    for col in (*cols, "owner kB/update", "learner kB/update", "vs single", "efficiency"):
        table.add_column(col, justify="right")
    single = run_single(args.batch, args.device, args.seconds)
    for topology in topologies(args.topologies):
        for exchange in ["-"] if topology == "single" else args.exchanges.split(","):
            r = (
                single
                if topology == "single"
                else run_cluster(topology, exchange, args.batch, args.device, args.seconds)
            )
            used = min(cores, int(r["processes"]))
            table.add_row(
                topology,
                exchange,
                str(int(r["processes"])),
                f"{r['updates/s']:.1f}",
                f"{r['env_steps/s']:.0f}",
                f"{r.get('stale', 0.0):.1%}",
                f"{r.get('owner B/update', 0.0) / 1e3:.0f}",
                f"{r.get('learner B/update', 0.0) / 1e3:.0f}",
                f"{r['updates/s'] / single['updates/s']:.2f}x",
                f"{r['updates/s'] / (used * bare):.2f}",
            )
    console.print(table)
    console.print(f"{time.monotonic() - started:.0f} s in all")


if __name__ == "__main__":
    main()
