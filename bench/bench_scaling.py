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
from typing import Any

import torch
import yaml
from rich.console import Console
from rich.table import Table

from pabal.config import placement, processes, validate_config
from pabal.testing.ports import free_port

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling benchmark scripts
from bench_cluster import base_config, sample_counters, single_rates

console = Console(width=160)
DEFAULT_TOPOLOGIES = "single,1/1/1,1/1/2,2/2/4,6/4/6"
# Learner counts the model extrapolates to, with a core each, on one node's ring.
PREDICTED = (1, 2, 4, 6, 16, 64, 256)


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def tree_cpu(root: int) -> dict[int, float]:
    """CPU seconds (user + system) of `root` and every process below it, by pid."""
    ticks = os.sysconf("SC_CLK_TCK")
    parent, cpu = {}, {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(entry.name)] = int(fields[1])
        cpu[int(entry.name)] = (int(fields[11]) + int(fields[12])) / ticks
    out, todo = {}, [root]
    while todo:
        pid = todo.pop()
        out[pid] = cpu.get(pid, 0.0)
        todo += [c for c, p in parent.items() if p == pid]
    return out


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


def _bare_worker(batch: int, device: str, seconds: float, out: Any) -> None:
    out.append(bare_rate(batch, device, seconds))


def concurrent_seconds(batch: int, device: str, k: int, seconds: float = 4.0) -> float:
    """Seconds per update of the bare loop while k copies of it run at once, one process each:
    what a learner's compute costs when k learners share the machine."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    out = ctx.Manager().list()
    procs = [ctx.Process(target=_bare_worker, args=(batch, device, seconds, out)) for _ in range(k)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    return sum(1 / r for r in out) / len(out)


def _ring_member(rank: int, size: int, port: int, numels: list[int], out: Any) -> None:
    from pabal.transport.collective import GlooCollective

    torch.set_num_threads(1)
    collective = GlooCollective(timeout_s=30.0)
    assert collective.join(port, "probe", rank, size)
    for numel in numels:
        x, times = torch.randn(numel), []
        for _ in range(60):
            t = time.perf_counter()
            collective.all_reduce(x)
            times.append(time.perf_counter() - t)
        if rank == 0:
            out[numel] = sorted(times)[len(times) // 2]


def ring_seconds(numels: list[int]) -> dict[int, float]:
    """p50 seconds of a two-member gloo all-reduce of each size, in spawned processes."""
    import multiprocessing as mp

    from pabal.transport.collective import StoreHost

    host = StoreHost(30.0)
    ctx = mp.get_context("spawn")
    out = ctx.Manager().dict()
    procs = [
        ctx.Process(target=_ring_member, args=(r, 2, host.port, numels, out)) for r in range(2)
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    return dict(out)


class Model:
    """updates/s of n learners computing shares of batch b on C cores:
        min(C / (n c(b/n) + w), 1 / (c(b/n) + r(n)))
    the CPU bound (every process's CPU per update must fit in the cores) and the round's
    critical path (a share's compute, then the ring). c(m): the bare loop's seconds per update
    on m samples, alone for one learner and with as many copies as cores running at once for
    more (cores that share a socket, or a host, slow each other down); w: CPU per update of
    everything but the learners' compute (measured on 1/1/1);
    r(n) = 2 (n - 1) (alpha + S / (n beta)), the ring's 2 (n - 1) steps of S / n bytes, alpha
    and beta fitted to a two-member ring of two sizes."""

    def __init__(
        self,
        compute: dict[int, float],
        loaded: dict[int, float],
        ring: dict[int, float],
        numel: int,
    ) -> None:
        # c(m) alone, and c(m) while as many learners as cores compute at once
        self.compute, self.loaded, self.numel = compute, loaded, numel
        (small, t_small), (large, t_large) = sorted(ring.items())
        # r(2) = 2 (alpha + 4 numel / (2 beta)) at each size
        self.per_byte = max((t_large - t_small) / (2 * 4 * (large - small) / 2), 0.0)
        self.alpha = max(t_small / 2 - self.per_byte * 4 * small / 2, 0.0)
        self.w = 0.0

    def ring(self, n: int) -> float:
        return 0.0 if n == 1 else 2 * (n - 1) * (self.alpha + self.per_byte * 4 * self.numel / n)

    def updates_per_s(self, n: int, batch: int, cores: int) -> float:
        share = -(-batch // n)
        c = self.compute[share] if n == 1 else self.loaded[share]
        return min(cores / (n * c + self.w), 1 / (c + self.ring(n)))


def config(root: Path, topology: str, exchange: str, batch: int, device: str, port: int) -> dict:
    actors, buffers, learners = (int(x) for x in topology.split("/"))
    data = base_config(root, actors, buffers, learners, port)
    data["algo"] = {"batch_size": batch}
    data["run"]["device"] = device
    data["owner"] = {"combine": exchange}
    return data


def run_single(batch: int, device: str, seconds: float) -> dict[str, float]:
    extra = {"algo": {"batch_size": batch}, "run": {"device": device}}
    steps, updates = single_rates(seconds, extra)
    return {"env_steps/s": steps, "updates/s": updates, "processes": 1}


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
            cpu0, t0 = tree_cpu(proc.pid), time.monotonic()
            time.sleep(seconds)
            last = sample_counters(endpoint, 2.0)
            cpu1, dt = tree_cpu(proc.pid), time.monotonic() - t0 + 2.0
        finally:
            proc.send_signal(2)
            proc.wait(120)
    out = rates(first, last, dt) | {"processes": count}
    used = {pid: cpu1[pid] - cpu0.get(pid, 0.0) for pid in cpu1}
    learners = {int(c.get("pid", -1)) for k, c in last.items() if k[0] == "learner"}
    updates = max(out["updates/s"] * dt, 1.0)
    # CPU per update of everything but the learners' compute (learner 0 shares the owner's
    # process: its compute is counted with the other learners' through the bare loop's rate)
    out["cpu/update"] = sum(used.values()) / updates
    out["learner cpu/update"] = sum(v for p, v in used.items() if p in learners) / updates
    return out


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


def prediction_table(model: Model, batch: int) -> Table:
    """The model with a core for every learner (no CPU bound), on this node's ring."""
    table = Table(title=f"the model with a core per learner, batch {batch}, this CPU's c and ring")
    for col in ("learners", "c(b/n) ms", "r(n) ms", "updates/s", "/ one learner"):
        table.add_column(col, justify="right")
    one = 1 / model.compute[batch]
    for n in PREDICTED:
        c, r = model.compute[-(-batch // n)], model.ring(n)
        u = 1 / (c + r)
        table.add_row(str(n), f"{1e3 * c:.1f}", f"{1e3 * r:.1f}", f"{u:.0f}", f"{u / one:.2f}")
    return table


def reduced_numel() -> int:
    """Floats one round reduces, averaged over the policy delay (the policy every 2nd round)."""
    from bench_learner import HIGH, LOW, OBS

    from pabal.algo.dsac import DSACModel
    from pabal.config import AlgoConfig

    flat = DSACModel(OBS, LOW, HIGH, AlgoConfig(hidden_layers=5)).flat
    always = flat["critic"].numel() + flat["mean_std"].numel()
    return always + (flat["policy"].numel() + flat["log_alpha"].numel()) // 2


def computing(topology: str, cores: int) -> int:
    return 1 if topology == "single" else min(int(topology.split("/")[2]), cores)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--topologies", default=DEFAULT_TOPOLOGIES)
    parser.add_argument("--exchanges", default="allreduce,sync")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    started = time.monotonic()
    tops = topologies(args.topologies)
    shares = {-(-args.batch // computing(t, cores)) for t in tops} | {args.batch}
    shares |= {-(-args.batch // n) for n in PREDICTED}
    compute = {m: 1 / bare_rate(m, args.device, 3.0) for m in sorted(shares)}
    parallel = {-(-args.batch // computing(t, cores)) for t in tops if computing(t, cores) > 1}
    loaded = {m: concurrent_seconds(m, args.device, cores) for m in sorted(parallel)}
    numel = reduced_numel()
    model = Model(compute, loaded, ring_seconds([numel // 8, numel]), numel)
    bare = 1 / compute[args.batch]
    console.print(
        f"bare loop, one thread: {', '.join(f'{m}: {1e3 * c:.1f} ms' for m, c in compute.items())}"
        f" per update; ring of 2: alpha {1e3 * model.alpha:.2f} ms, "
        f"{1e3 * model.per_byte * 1e6:.2f} ms/MB; with {cores} at once: "
        f"{', '.join(f'{m}: {1e3 * c:.1f} ms' for m, c in loaded.items())}"
    )
    table = Table(
        title=f"batch {args.batch}, {args.device}, {cpu_name()}, {cores} cores; "
        f"bare loop {bare:.1f} updates/s on one thread"
    )
    cols = ("topology", "exchange", "processes", "updates/s", "model", "env steps/s", "stale")
    for col in (*cols, "owner kB/upd", "learner kB/upd", "CPU ms/upd", "vs single", "effic."):
        table.add_column(col, justify="right")
    single = run_single(args.batch, args.device, args.seconds)
    for topology in tops:
        for exchange in ["-"] if topology == "single" else args.exchanges.split(","):
            r = (
                single
                if topology == "single"
                else run_cluster(topology, exchange, args.batch, args.device, args.seconds)
            )
            n = computing(topology, cores)
            if (topology, exchange) == ("1/1/1", "allreduce"):
                model.w = max(r["cpu/update"] - compute[args.batch], 0.0)
            predicted = (
                f"{model.updates_per_s(n, args.batch, cores):.1f}"
                if exchange == "allreduce" and model.w > 0
                else ""
            )
            used = min(cores, int(r["processes"]))
            table.add_row(
                topology,
                exchange,
                str(int(r["processes"])),
                f"{r['updates/s']:.1f}",
                predicted,
                f"{r['env_steps/s']:.0f}",
                f"{r.get('stale', 0.0):.1%}",
                f"{r.get('owner B/update', 0.0) / 1e3:.0f}",
                f"{r.get('learner B/update', 0.0) / 1e3:.0f}",
                f"{1e3 * r['cpu/update']:.1f}" if "cpu/update" in r else "",
                f"{r['updates/s'] / single['updates/s']:.2f}x",
                f"{r['updates/s'] / (used * bare):.2f}",
            )
    console.print(table)
    console.print(prediction_table(model, args.batch))
    console.print(
        f"model: w = {1e3 * model.w:.1f} ms of CPU per update besides the learners' compute "
        f"(from 1/1/1 allreduce); {time.monotonic() - started:.0f} s in all"
    )


if __name__ == "__main__":
    main()
