"""A local copy of the policy that follows the parameter owner's broadcasts (actor, evaluator)."""

from __future__ import annotations

import numpy as np
import torch

from pabal.algo.networks import TanhGaussianPolicy
from pabal.messages import WeightsMessage
from pabal.transport.base import Channel, Subscription, Transport


def load_policy(policy: TanhGaussianPolicy, flat: np.ndarray | None) -> bool:
    """Load a flat policy vector; False (and nothing changed) if it does not fit."""
    n = sum(p.numel() for p in policy.parameters())
    if flat is None or flat.shape != (n,) or not np.isfinite(flat).all():
        return False
    with torch.no_grad():
        torch.nn.utils.vector_to_parameters(torch.from_numpy(flat.copy()), policy.parameters())
    return True


class PolicyCopy:
    """Takes the newest weights by (incarnation, version). The transport delivers only the
    policy of this run's size (`Channel.POLICY`'s meaning)."""

    def __init__(self, policy: TanhGaussianPolicy, transport: Transport) -> None:
        self.policy = policy
        self.version = -1
        self.incarnation = -1
        self._weights: Subscription[WeightsMessage] = transport.subscribe(Channel.POLICY)

    def update(self) -> None:
        received = self._weights.drain()
        if not received:
            return
        latest = received[-1]
        if (latest.incarnation, latest.version) <= (self.incarnation, self.version):
            return
        with torch.no_grad():
            flat = torch.from_numpy(latest.groups["policy"].copy())
            torch.nn.utils.vector_to_parameters(flat, self.policy.parameters())
        self.incarnation, self.version = latest.incarnation, latest.version
