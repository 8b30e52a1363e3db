"""Small policy files for the experiments' tests (the merge env's 56-dim state, 2 actions)."""

from __future__ import annotations

from pathlib import Path

import torch

from pabal.algo.networks import TanhGaussianPolicy
from pabal.experiments.policy_file import save_policy

LOW, HIGH = torch.tensor([-3.0, -0.7]), torch.tensor([3.0, 0.7])


def tiny_policy(seed: int = 0) -> TanhGaussianPolicy:
    torch.manual_seed(seed)
    return TanhGaussianPolicy(56, LOW, HIGH, layers=1, units=16, activation="gelu")


def tiny_policy_file(path: Path, seed: int = 0) -> Path:
    return save_policy(path, tiny_policy(seed), {"run": f"tiny-{seed}", "updates": 0})
