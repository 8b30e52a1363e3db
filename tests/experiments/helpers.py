"""Small policy files for the experiments' tests (the merge env's 56-dim state, 2 actions)."""

from __future__ import annotations

from pathlib import Path

import torch

from pabal.algo.networks import TanhGaussianPolicy
from pabal.experiments.policy_file import save_policy

LOW, HIGH = torch.tensor([-3.0, -0.7]), torch.tensor([3.0, 0.7])


def tiny_policy(seed: int = 0, obs_dim: int = 56) -> TanhGaussianPolicy:
    torch.manual_seed(seed)
    return TanhGaussianPolicy(obs_dim, LOW, HIGH, layers=1, units=16, activation="gelu")


def tiny_policy_file(path: Path, seed: int = 0, env_kwargs: dict | None = None) -> Path:
    """A policy file; with `env_kwargs` it says it was trained in the merge env with them (a
    `steer_rate` adds the state's 58th element)."""
    trained: dict = {"run": f"tiny-{seed}", "updates": 0}
    obs_dim = 56
    if env_kwargs is not None:
        trained |= {"env": "pabal/OnRampMerge-v0", "env_kwargs": env_kwargs}
        obs_dim = 58 if "steer_rate" in env_kwargs else 57
    return save_policy(path, tiny_policy(seed, obs_dim), trained)
