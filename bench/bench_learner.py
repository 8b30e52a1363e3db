"""Learner throughput: DSAC updates per second beside a bare forward-backward-Adam loop and
Stable-Baselines3's SAC `train()` step (the peer a user would pick instead).

All run in this process, interleaved in rounds, at batch 256 with 5 x 256 networks (GELU for
DSAC and the bare loop, SB3's default ReLU) and the merge env's sizes (56-dim state, 2-dim
action). Each case's FLOPs per update are counted once (torch's FlopCounterMode), so the
table also gives the GFLOP/s it achieves: the bare loop's is the practical limit of the
device. The figures to quote are the ratios, which the machine's load affects far less than the
absolute rates.

    python bench/bench_learner.py [--seconds 5] [--rounds 3] [--threads 1] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from rich.console import Console
from rich.table import Table
from torch.utils.flop_counter import FlopCounterMode

from pabal.algo.dsac import DSACModel, DSACOptimizer, compute_gradients
from pabal.algo.networks import mlp
from pabal.config import AlgoConfig
from pabal.messages import Batch

OBS, ACT, BATCH = 56, 2, 256
LOW, HIGH = torch.tensor([-3.0, -0.7]), torch.tensor([3.0, 0.7])


def random_batch(device: torch.device) -> Batch:
    return Batch(
        torch.randn(BATCH, OBS, device=device),
        torch.rand(BATCH, ACT, device=device) * 2 - 1,
        torch.randn(BATCH, device=device),
        torch.randn(BATCH, OBS, device=device),
        torch.zeros(BATCH, device=device),
    )


def bare_loop(precision: str, device: torch.device) -> Callable[[], None]:
    """One forward, backward and Adam step of a policy-sized and a critic-sized MLP."""
    policy = mlp(OBS, 2 * ACT, 5, 256, "gelu").to(device)
    critic = mlp(OBS + ACT, 2, 5, 256, "gelu").to(device)
    opt = torch.optim.Adam([*policy.parameters(), *critic.parameters()], lr=1e-4)
    batch = random_batch(device)
    x = torch.cat([batch.obs, batch.action], -1)

    def step() -> None:
        with torch.autocast(device.type, torch.bfloat16, enabled=precision == "bf16"):
            loss = policy(batch.obs).float().pow(2).mean() + critic(x).float().pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    return step


def dsac_update(name: str, precision: str, device: torch.device) -> Callable[[], None]:
    """compute_gradients (the learner's half) then apply (the owner's half)."""
    model = DSACModel(OBS, LOW, HIGH, AlgoConfig(name=name, precision=precision)).to(device)
    opt = DSACOptimizer(model, total_updates=10**6)
    batch = random_batch(device)
    gen = torch.Generator(device=device).manual_seed(0)
    return lambda: opt.apply(compute_gradients(model, batch, gen))


def sb3_sac_update(device: torch.device) -> Callable[[], None] | None:
    """One gradient step of Stable-Baselines3's SAC (twin critics, automatic entropy) on a
    replay buffer of random transitions; None when SB3 is not installed (`.[bench]`)."""
    try:
        from stable_baselines3 import SAC
        from stable_baselines3.common.logger import configure
    except ImportError:
        return None
    space = gym.spaces.Box(-1.0, 1.0, (OBS,), np.float32)
    env = _StaticEnv(space, gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32))
    model = SAC("MlpPolicy", env, batch_size=BATCH, policy_kwargs={"net_arch": [256] * 5},
                device=device, seed=0)  # fmt: skip
    model.set_logger(configure(None, []))
    model._current_progress_remaining = 1.0
    rng = np.random.default_rng(0)
    for _ in range(2 * BATCH):
        obs = rng.standard_normal((1, OBS)).astype(np.float32)
        act = rng.uniform(-1, 1, (1, ACT)).astype(np.float32)
        model.replay_buffer.add(obs, obs, act, np.zeros(1), np.zeros(1), [{}])
    return lambda: model.train(gradient_steps=1, batch_size=BATCH)


class _StaticEnv(gym.Env):
    """Only its spaces are used: SB3 builds its networks and buffer from them."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space, self.action_space = observation_space, action_space


# Updates the FLOPs are averaged over: DSAC updates its policy every `delay` (2) steps.
FLOP_UPDATES = 4


def flops(step: Callable[[], None]) -> float:
    """Mean floating-point operations per update over FLOP_UPDATES consecutive updates (matrix
    products dominate; torch counts them)."""
    with FlopCounterMode(display=False) as counter:
        for _ in range(FLOP_UPDATES):
            step()
    return counter.get_total_flops() / FLOP_UPDATES


def rate(step: Callable[[], None], seconds: float, device: torch.device) -> float:
    for _ in range(3):
        step()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        n += 1
    if device.type == "cuda":
        torch.cuda.synchronize()
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--seconds", type=float, default=5.0, help="per case per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: torch sees no CUDA device")
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cases = {
        "bare fp32": bare_loop("fp32", device),
        "bare bf16": bare_loop("bf16", device),
        "dsac fp32": dsac_update("dsac", "fp32", device),
        "dsac bf16": dsac_update("dsac", "bf16", device),
        "dsac-t fp32": dsac_update("dsac-t", "fp32", device),
        "dsac-t bf16": dsac_update("dsac-t", "bf16", device),
    }
    peer = sb3_sac_update(device)
    if peer is not None:
        cases["sb3 sac fp32"] = peer
    work = {label: flops(step) for label, step in cases.items()}
    best = dict.fromkeys(cases, 0.0)
    for _ in range(args.rounds):  # interleave so load changes hit every case alike
        for label, step in cases.items():
            best[label] = max(best[label], rate(step, args.seconds, device))
    where = f"{args.threads} thread(s)" if device.type == "cpu" else args.device
    table = Table(title=f"updates/s, batch {BATCH}, 5x256 networks, {where}")
    columns = ["case", "updates/s", "/ bare fp32", "/ sb3 sac", "MFLOP/update", "GFLOP/s"]
    for col in columns:
        table.add_column(col, justify="right")
    sb3 = best.get("sb3 sac fp32")
    for label, value in best.items():
        table.add_row(
            label,
            f"{value:.1f}",
            f"{value / best['bare fp32']:.2f}",
            f"{value / sb3:.2f}" if sb3 else "-",
            f"{work[label] / 1e6:.0f}",
            f"{work[label] * value / 1e9:.1f}",
        )
    Console().print(table)
    if peer is None:
        print("sb3 sac: not installed (pip install -e '.[bench]')")


if __name__ == "__main__":
    main()
