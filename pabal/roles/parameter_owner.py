"""Parameter owner: the one place weights change. Applies gradients, broadcasts versions."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from pabal.algo.dsac import DSACModel, DSACOptimizer, average_gradients
from pabal.algo.flat import wire_tensor
from pabal.messages import Gradients, WeightsMessage
from pabal.roles.rounds import RoundPlan
from pabal.runtime.clock import WALL_CLOCK, Clock
from pabal.transport.base import Channel, Subscription, Transport

# sync: the current round, still missing some shares this long after it could first be
# applied, is applied with the shares it has, so a dead or restarting learner slows training but
# does not stop it.
ROUND_TIMEOUT_S = 2.0


class ParameterOwnerRole:
    """Turns gradients into updates; drops those computed on weights too old to trust.

    combine "async": each gradient is one update on arrival, if at most `max_staleness`
    versions old. combine "allreduce": the learners update the owner's model themselves
    (`pabal.roles.reducing`); the owner takes no gradients and only sends the policy on.
    combine "sync": update v is the sample-weighted mean of round v's shares (`RoundPlan` says
    whose, on which weights). Rounds are applied in order, as soon as their
    shares are in (or `ROUND_TIMEOUT_S` after they could be); shares of rounds already applied
    are dropped.
    """

    def __init__(
        self,
        model: DSACModel,
        optimizer: DSACOptimizer,
        transport: Transport,
        *,
        combine: Literal["sync", "async", "allreduce"] = "sync",
        learners: int = 1,
        plan: RoundPlan | None = None,
        max_staleness: int = 0,
        publish_interval: int = 1,
        policy_interval_s: float = 0.0,
        clock: Clock = WALL_CLOCK,
    ) -> None:
        self.model = model
        self.clock = clock
        self.optimizer = optimizer
        self.transport = transport
        self.combine = combine
        self.learners = learners
        # async: one group, every gradient for the version it was computed on
        self.plan = plan if combine == "sync" and plan is not None else RoundPlan(learners)
        self.max_staleness = max_staleness
        self.publish_interval = publish_interval
        # The actors' and evaluator's copy is sent at most this often (0: every version).
        self.policy_interval_s = policy_interval_s
        self._policy_sent_at = -float("inf")
        self.stale_dropped = 0
        self.rejected = 0
        self.partial_rounds = 0
        self.last_stats: dict[str, float] = {}
        # sync: shares by round, then by learner, and when each round's first share came
        self._rounds: dict[int, dict[int, Gradients[np.ndarray]]] = {}
        self._first_share_at: dict[int, float] = {}
        self._current_since = 0.0  # when the current round became current
        self._followed = model.version  # allreduce: the version the policy was last sent at
        self._inbox: Subscription[Gradients[np.ndarray]] = transport.subscribe(Channel.GRADIENTS)

    @property
    def version(self) -> int:
        return self.model.version

    def step(self) -> bool:
        """Take every gradient that has arrived, then close a sync round that waited too long."""
        if self.combine == "allreduce":
            return self._follow()
        messages = self._inbox.drain()
        for msg in messages:
            self.apply(msg)
        if self._rounds and self.clock() - self._round_clock() > ROUND_TIMEOUT_S:
            self.partial_rounds += 1
            if self.version in self._rounds:
                self._close_round(self.version)
            else:
                self._skip_round()
            self._close_complete_rounds()
        return bool(messages)

    def _follow(self) -> bool:
        """allreduce: the version moves under the owner; send the policy on at its interval."""
        self.rejected += len(self._inbox.drain())  # no learner sends gradients
        moved = self.version != self._followed
        if moved and self.clock() - self._policy_sent_at >= self.policy_interval_s:
            self.publish_policy()
            self._followed = self.version
        return False

    def apply(self, msg: Gradients[np.ndarray]) -> bool:
        """Accept a gradient (into an update or a pending round); False if dropped."""
        if not self._fits(msg):
            self.rejected += 1
            return False
        if self.combine == "async":
            stale = self.version - msg.version > self.max_staleness
        else:
            stale = msg.round < self.version  # that round has been applied
        if stale or msg.incarnation != self.model.incarnation:
            self.stale_dropped += 1
            return False
        if self.combine == "async":
            self._update([msg])
            return True
        shares = self._rounds.setdefault(msg.round, {})
        if shares and _has_policy(msg) != _has_policy(next(iter(shares.values()))):
            self.rejected += 1  # learners disagree on the policy delay: not one update
            return False
        self._first_share_at.setdefault(msg.round, self.clock())
        shares[msg.learner] = msg  # a learner's repeat for the round replaces its share
        self._close_complete_rounds()
        return True

    def _close_complete_rounds(self) -> None:
        while len(self._rounds.get(self.version, ())) >= len(self.plan.members(self.version)):
            self._close_round(self.version)

    def _round_clock(self) -> float:
        """The timeout runs from when the current round could first be applied: it is current
        and some share of a pending round is in (a whole group may be gone)."""
        return max(self._current_since, min(self._first_share_at.values()))

    def _close_round(self, round_: int) -> None:
        del self._first_share_at[round_]
        self._update(list(self._rounds.pop(round_).values()))
        self._current_since = self.clock()

    def _skip_round(self) -> None:
        """No share of the current round came while later rounds' did (its whole group is gone):
        publish the same weights as the next version, so the other groups go on."""
        self.model.version += 1
        self._current_since = self.clock()
        self.publish()

    def _update(self, messages: list[Gradients[np.ndarray]]) -> None:
        device = self.model.log_alpha.device
        grads = [m.map(lambda a: wire_tensor(a).to(device)) for m in messages]
        combined = (
            grads[0] if len(grads) == 1 else average_gradients(grads, [m.samples for m in messages])
        )
        self.optimizer.apply(combined)
        self.last_stats = {**self.last_stats, **combined.stats}  # policy stats come every delay
        if self.version % self.publish_interval == 0:
            self.publish(groups=[self.plan.enabled_by(self.version)])

    def _fits(self, msg: Gradients[np.ndarray]) -> bool:
        """This learner's round, on weights not from this owner's future (sizes, magnitudes
        and indices the transport has checked: `Gradients.fault`)."""
        if not self.plan.may_compute(msg.learner, msg.round, msg.version):
            return False  # not this learner's round, or weights too old for it
        return msg.incarnation != self.model.incarnation or msg.version <= self.version

    def publish(self, groups: list[int] | None = None) -> None:
        """Send the current weights to learner `groups` (default: every group, and the policy
        whenever it is sent) and the policy to the actors, if `policy_interval_s` has passed."""
        wanted = [
            g
            for g in (range(self.plan.groups) if groups is None else groups)
            if self.transport.wanted(Channel.WEIGHTS, g)
        ]
        weights = self.get_variables(DSACModel.GROUPS) if wanted else None
        for group in wanted:
            self.transport.publish(Channel.WEIGHTS, weights, group)
        if groups is None or self.clock() - self._policy_sent_at >= self.policy_interval_s:
            self.publish_policy()

    def publish_policy(self) -> None:
        """Send the current policy to the actors and the evaluator now."""
        if self.transport.wanted(Channel.POLICY):
            self.transport.publish(Channel.POLICY, self.get_variables(("policy",)))
            self._policy_sent_at = self.clock()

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
