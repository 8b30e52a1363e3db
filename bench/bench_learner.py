"""Learner throughput: DSAC updates per second beside a bare forward-backward-Adam loop.

Both run in this process, interleaved in rounds, on one thread, at batch 256 with the paper's
5 x 256 GELU networks and the merge env's sizes (56-dim state, 2-dim action). The figures to
quote are the ratios, which the machine's load affects far less than the absolute rates.

    python bench/bench_learner.py [--seconds 5] [--rounds 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
from rich.console import Console
from rich.table import Table

from pabal.algo.dsac import DSACModel, DSACOptimizer, compute_gradients
from pabal.algo.networks import mlp
from pabal.config import AlgoConfig
from pabal.messages import Batch

OBS, ACT, BATCH = 56, 2, 256
LOW, HIGH = torch.tensor([-3.0, -0.7]), torch.tensor([3.0, 0.7])


def random_batch() -> Batch:
    return Batch(
        torch.randn(BATCH, OBS),
        torch.rand(BATCH, ACT) * 2 - 1,
        torch.randn(BATCH),
        torch.randn(BATCH, OBS),
        torch.zeros(BATCH),
    )


def bare_loop(precision: str) -> Callable[[], None]:
    """One forward, backward and Adam step of a policy-sized and a critic-sized MLP."""
    policy = mlp(OBS, 2 * ACT, 5, 256, "gelu")
    critic = mlp(OBS + ACT, 2, 5, 256, "gelu")
    opt = torch.optim.Adam([*policy.parameters(), *critic.parameters()], lr=1e-4)
    batch = random_batch()
    x = torch.cat([batch.obs, batch.action], -1)

    def step() -> None:
        with torch.autocast("cpu", torch.bfloat16, enabled=precision == "bf16"):
            loss = policy(batch.obs).float().pow(2).mean() + critic(x).float().pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step


def dsac_update(name: str, precision: str) -> Callable[[], None]:
    """compute_gradients (the learner's half) then apply (the owner's half)."""
    model = DSACModel(OBS, LOW, HIGH, AlgoConfig(name=name, precision=precision))
    opt = DSACOptimizer(model, total_updates=10**6)
    batch = random_batch()
    gen = torch.Generator().manual_seed(0)
    return lambda: opt.apply(compute_gradients(model, batch, gen))


def rate(step: Callable[[], None], seconds: float) -> float:
    for _ in range(3):
        step()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        n += 1
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="per case per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cases = {
        "bare fp32": bare_loop("fp32"),
        "bare bf16": bare_loop("bf16"),
        "dsac fp32": dsac_update("dsac", "fp32"),
        "dsac bf16": dsac_update("dsac", "bf16"),
        "dsac-t fp32": dsac_update("dsac-t", "fp32"),
        "dsac-t bf16": dsac_update("dsac-t", "bf16"),
    }
    best = dict.fromkeys(cases, 0.0)
    for _ in range(args.rounds):  # interleave so load changes hit every case alike
        for label, step in cases.items():
            best[label] = max(best[label], rate(step, args.seconds))
    table = Table(title=f"updates/s, batch {BATCH}, 5x256 GELU, {args.threads} thread(s)")
    for col in ("case", "updates/s", "/ bare fp32", "/ 49 (DSAC-v1 here)"):
        table.add_column(col, justify="right")
    for label, value in best.items():
        table.add_row(
            label, f"{value:.1f}", f"{value / best['bare fp32']:.2f}", f"{value / 49:.2f}"
        )
    Console().print(table)


if __name__ == "__main__":
    main()
