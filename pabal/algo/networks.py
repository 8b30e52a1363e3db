"""Policy and value-distribution networks (the paper: 5 hidden layers of 256 GELU units)."""

from __future__ import annotations

import math
from itertools import pairwise

import torch
import torch.nn.functional as F
from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "gelu": nn.GELU,
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "silu": nn.SiLU,
}

# Policy log-std range (as in DSAC-v1), squashed smoothly rather than clipped.
LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


def mlp(in_dim: int, out_dim: int, layers: int, units: int, activation: str) -> nn.Sequential:
    """`layers` hidden layers of `units` units, activation between them, linear output."""
    act = ACTIVATIONS[activation]
    dims = [in_dim] + [units] * layers
    body: list[nn.Module] = []
    for a, b in pairwise(dims):
        body += [nn.Linear(a, b), act()]
    return nn.Sequential(*body, nn.Linear(dims[-1], out_dim))


class TanhGaussianPolicy(nn.Module):
    """pi(a|s): a Gaussian squashed by tanh and scaled to the action bounds."""

    # Buffers (register_buffer below): nn.Module's attribute lookup alone types them loosely.
    scale: torch.Tensor
    bias: torch.Tensor

    def __init__(
        self,
        obs_dim: int,
        low: torch.Tensor,
        high: torch.Tensor,
        layers: int,
        units: int,
        activation: str,
    ) -> None:
        super().__init__()
        self.act_dim = low.numel()
        self.net = mlp(obs_dim, 2 * self.act_dim, layers, units, activation)
        self.register_buffer("scale", (high - low) / 2)
        self.register_buffer("bias", (high + low) / 2)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std of the pre-tanh Gaussian."""
        mean, raw = self.net(obs).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1)
        return mean, log_std

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action and its log-probability (with the tanh and scale Jacobian)."""
        mean, log_std = self(obs)
        mean, log_std = mean.float(), log_std.float()
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        u = mean + log_std.exp() * noise
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 - tanh(u)^2) written stably.
        log_prob = log_prob - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        log_prob = log_prob - torch.log(self.scale).sum()
        return self.bias + self.scale * torch.tanh(u), log_prob

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action used for evaluation and online application."""
        mean, _ = self(obs)
        return self.bias + self.scale * torch.tanh(mean.float())


class DistributionalCritic(nn.Module):
    """Z(s, a) ~ N(Q(s, a), sigma(s, a)^2): the return distribution's mean and std heads."""

    def __init__(
        self, obs_dim: int, act_dim: int, layers: int, units: int, activation: str, min_std: float
    ) -> None:
        super().__init__()
        self.net = mlp(obs_dim + act_dim, 2, layers, units, activation)
        self.min_std = min_std

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.net(torch.cat([obs, action], dim=-1)).float().unbind(-1)
        return mean, F.softplus(raw) + self.min_std
