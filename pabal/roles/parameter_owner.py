"""Parameter owner: the one place weights change. Applies gradients, broadcasts versions."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from pabal.algo.dsac import DSACModel, DSACOptimizer, Gradients
from pabal.algo.flat import wire_tensor
from pabal.messages import GradientMessage, WeightsMessage
from pabal.transport.base import Channel, Transport

# Larger entries would overflow Adam's float32 second moment (g^2 > 3.4e38) and kill those
# coordinates for good; anything below is left to Adam, which is invariant to gradient scale.
MAX_ABS_GRADIENT = 1e15


class ParameterOwnerRole:
    """Applies gradients in arrival order; drops those computed on weights too old to trust."""

    def __init__(
        self,
        model: DSACModel,
        optimizer: DSACOptimizer,
        transport: Transport,
        *,
        max_staleness: int,
        publish_interval: int,
    ) -> None:
        self.model = model
        self.optimizer = optimizer
        self.transport = transport
        self.max_staleness = max_staleness
        self.publish_interval = publish_interval
        self.stale_dropped = 0
        self.rejected = 0
        self.last_stats: dict[str, float] = {}
        self._inbox = transport.subscribe(Channel.GRADIENTS)

    @property
    def version(self) -> int:
        return self.model.version

    def step(self) -> bool:
        """Apply every gradient that has arrived; publish weights every `publish_interval`."""
        messages: list[GradientMessage] = self._inbox.drain()
        for msg in messages:
            self.apply(msg)
        return bool(messages)

    def apply(self, msg: GradientMessage) -> bool:
        if not self._fits(msg):
            self.rejected += 1
            return False
        stale = self.version - msg.version > self.max_staleness
        if stale or msg.incarnation != self.model.incarnation:
            self.stale_dropped += 1
            return False
        self.optimizer.apply(_to_gradients(msg, self.model.log_alpha.device))
        self.last_stats = {**self.last_stats, **msg.stats}  # policy stats come every delay
        if self.version % self.publish_interval == 0:
            self.publish()
        return True

    def _fits(self, msg: GradientMessage) -> bool:
        """Sizes match the model, values are finite, and the version is not from the future."""
        flat = self.model.flat
        pairs = [(msg.critic, "critic"), (msg.batch_mean_std, "mean_std")]
        if (msg.policy is None) != (msg.log_alpha is None):
            return False
        if msg.policy is not None:
            pairs += [(msg.policy, "policy"), (msg.log_alpha, "log_alpha")]
        for array, group in pairs:
            if array.shape != (flat[group].numel(),) or not np.isfinite(array).all():
                return False
            if group != "mean_std" and array.size and np.abs(array).max() > MAX_ABS_GRADIENT:
                return False
        if msg.version < 0:
            return False
        return msg.incarnation != self.model.incarnation or msg.version <= self.version

    def publish(self) -> None:
        """Broadcast the current weights (all groups to learners, the policy to actors)."""
        if self.transport.wanted(Channel.WEIGHTS):
            self.transport.publish(Channel.WEIGHTS, self.get_variables(DSACModel.GROUPS))
        if self.transport.wanted(Channel.POLICY):
            self.transport.publish(Channel.POLICY, self.get_variables(("policy",)))

    def get_variables(self, groups: tuple[str, ...]) -> WeightsMessage:
        """A copy of the requested weight groups at the current version."""
        weights = self.model.weights(groups)
        copies = {g: w.detach().cpu().numpy().copy() for g, w in weights.items()}
        return WeightsMessage(
            incarnation=self.model.incarnation, version=self.version, groups=copies
        )

    def save(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "weights": {g: w.detach().cpu().clone() for g, w in self.model.weights().items()},
            "optimizer": self.optimizer.state_dict(),
            "stale_dropped": self.stale_dropped,
        }

    def restore(self, state: dict[str, Any]) -> None:
        self.model.load_weights(state["weights"], int(state["version"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.stale_dropped = int(state["stale_dropped"])


def _to_gradients(msg: GradientMessage, device: torch.device) -> Gradients:
    def dev(a: np.ndarray | None) -> torch.Tensor | None:
        return None if a is None else wire_tensor(a).to(device)

    return Gradients(
        version=msg.version,
        critic=dev(msg.critic),
        policy=dev(msg.policy),
        log_alpha=dev(msg.log_alpha),
        batch_mean_std=dev(msg.batch_mean_std),
        stats=msg.stats,
    )
