"""The policy's mean action in plain numpy, for driving one env step at a time.

Evaluation and demonstrations ask for one action per step. For a single observation torch's
per-module dispatch costs more than the arithmetic of the five 256-unit layers; the same
layers as numpy matrix products give the same action (to float32 rounding) several times
faster, which is what lets `pabal eval` run its tens of thousands of trials.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import erf
from torch import nn

from pabal.algo.networks import ACTIVATIONS, TanhGaussianPolicy


def _gelu(x: np.ndarray) -> np.ndarray:
    return 0.5 * x * (1.0 + erf(x * np.float32(1.0 / np.sqrt(2.0))))


def _silu(x: np.ndarray) -> np.ndarray:
    return x / (1.0 + np.exp(-x))


def _elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0.0)))


NUMPY_ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "gelu": _gelu,
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "elu": _elu,
    "silu": _silu,
}


@dataclass(frozen=True)
class NumpyPolicy:
    """The layers of a `TanhGaussianPolicy` as float32 arrays: [(W, b)] and the activation."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    activation: Callable[[np.ndarray], np.ndarray]
    scale: np.ndarray
    bias: np.ndarray

    @classmethod
    def from_torch(cls, policy: TanhGaussianPolicy) -> NumpyPolicy:
        linears = [m for m in policy.net if isinstance(m, nn.Linear)]
        act = type(policy.net[1])
        name = next(n for n, c in ACTIVATIONS.items() if c is act)
        return cls(
            layers=tuple(
                (m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
                for m in linears
            ),
            activation=NUMPY_ACTIVATIONS[name],
            scale=policy.scale.numpy().astype(np.float32),
            bias=policy.bias.numpy().astype(np.float32),
        )

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """bias + scale * tanh(mean), as `TanhGaussianPolicy.mean_action`."""
        h = np.asarray(obs, dtype=np.float32)
        for w, b in self.layers[:-1]:
            h = self.activation(h @ w + b)
        w, b = self.layers[-1]
        mean = (h @ w + b)[: len(self.scale)]
        return (self.bias + self.scale * np.tanh(mean)).astype(np.float64)
