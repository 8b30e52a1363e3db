"""Parameter owner: the one place weights change. Applies gradients, broadcasts versions."""

from __future__ import annotations

import time
from typing import Any, Literal

import numpy as np

from pabal.algo.dsac import DSACModel, DSACOptimizer, average_gradients
from pabal.algo.flat import wire_tensor
from pabal.messages import Gradients, WeightsMessage
from pabal.transport.base import Channel, Transport

# Larger entries would overflow Adam's float32 second moment (g^2 > 3.4e38) and kill those
# coordinates for good; anything below is left to Adam, which is invariant to gradient scale.
MAX_ABS_GRADIENT = 1e15
# sync: a round still missing some learners' shares this long after its first one is applied
# with the shares it has, so a dead or restarting learner slows training but does not stop it.
ROUND_TIMEOUT_S = 2.0


class ParameterOwnerRole:
    """Turns gradients into updates; drops those computed on weights too old to trust.

    combine "async": each gradient is one update on arrival, if at most `max_staleness`
    versions old. combine "sync": each of the `learners` sends one share of a batch computed on
    the current version; the owner applies their sample-weighted mean as one update when all
    shares are in (or `ROUND_TIMEOUT_S` after the first), and drops shares of older versions.
    """

    def __init__(
        self,
        model: DSACModel,
        optimizer: DSACOptimizer,
        transport: Transport,
        *,
        combine: Literal["sync", "async"] = "sync",
        learners: int = 1,
        max_staleness: int = 0,
        publish_interval: int = 1,
    ) -> None:
        self.model = model
        self.optimizer = optimizer
        self.transport = transport
        self.combine = combine
        self.learners = learners
        self.max_staleness = max_staleness if combine == "async" else 0
        self.publish_interval = publish_interval
        self.stale_dropped = 0
        self.rejected = 0
        self.partial_rounds = 0
        self.last_stats: dict[str, float] = {}
        self._round: dict[int, Gradients[np.ndarray]] = {}  # sync: this version's shares by learner
        self._round_opened = 0.0
        self._inbox = transport.subscribe(Channel.GRADIENTS)

    @property
    def version(self) -> int:
        return self.model.version

    def step(self) -> bool:
        """Take every gradient that has arrived, then close a sync round that waited too long."""
        messages: list[Gradients[np.ndarray]] = self._inbox.drain()
        for msg in messages:
            self.apply(msg)
        if self._round and time.monotonic() - self._round_opened > ROUND_TIMEOUT_S:
            self.partial_rounds += 1
            self._close_round()
        return bool(messages)

    def apply(self, msg: Gradients[np.ndarray]) -> bool:
        """Accept a gradient (into an update or the current round); False if dropped."""
        if not self._fits(msg):
            self.rejected += 1
            return False
        stale = self.version - msg.version > self.max_staleness
        if stale or msg.incarnation != self.model.incarnation:
            self.stale_dropped += 1
            return False
        if self.combine == "async":
            self._update([msg])
            return True
        if self._round and _has_policy(msg) != _has_policy(next(iter(self._round.values()))):
            self.rejected += 1  # learners disagree on the policy delay: not one update
            return False
        if not self._round:
            self._round_opened = time.monotonic()
        self._round[msg.learner] = msg  # a learner's repeat for the version replaces its share
        if len(self._round) >= self.learners:
            self._close_round()
        return True

    def _close_round(self) -> None:
        shares, self._round = list(self._round.values()), {}
        self._update(shares)

    def _update(self, messages: list[Gradients[np.ndarray]]) -> None:
        device = self.model.log_alpha.device
        grads = [m.map(lambda a: wire_tensor(a).to(device)) for m in messages]
        combined = (
            grads[0] if len(grads) == 1 else average_gradients(grads, [m.samples for m in messages])
        )
        self.optimizer.apply(combined)
        self.last_stats = {**self.last_stats, **combined.stats}  # policy stats come every delay
        if self.version % self.publish_interval == 0:
            self.publish()

    def _fits(self, msg: Gradients[np.ndarray]) -> bool:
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
        if msg.version < 0 or msg.samples < 1 or not 0 <= msg.learner < self.learners:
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


def _has_policy(msg: Gradients[np.ndarray]) -> bool:
    return msg.policy is not None
