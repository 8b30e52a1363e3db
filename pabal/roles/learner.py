"""Learner: fetches batches from buffers and turns them into DSAC gradients."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from pabal.algo.dsac import DSACModel, compute_gradients
from pabal.algo.flat import wire_tensor
from pabal.messages import Batch, Gradients, WeightsMessage
from pabal.roles.batches import BatchSource
from pabal.roles.rounds import RoundPlan
from pabal.runtime.clock import WALL_CLOCK, Clock
from pabal.transport.base import Channel, Subscription, Transport

# How long a learner waits for newer weights before computing on the ones it has again.
PACE_TIMEOUT_S = 1.0


class LearnerRole:
    """Computes gradients against the newest weights it holds; never changes weights itself.
    Under sync it computes shares of its group's rounds (`RoundPlan`), under async one
    gradient per version it receives (`gradients_per_version`).

    A learner in the parameter owner's process (`shares_model`) computes on the owner's model,
    which the owner updates in place: it loads no weights and receives none, and it computes
    only the current round. Computing ahead would hold the owner's thread for a whole gradient
    while other groups' shares wait to be applied and their learners wait for weights.
    """

    def __init__(
        self,
        index: int,
        model: DSACModel,
        transport: Transport,
        *,
        num_buffers: int,
        batch_size: int,
        seed: int,
        gradients_per_version: int = 1,
        plan: RoundPlan | None = None,
        shares_model: bool = False,
        clock: Clock = WALL_CLOCK,
    ) -> None:
        self.index = index
        self.model = model
        self.clock = clock
        self.transport = transport
        self.batches = BatchSource(
            transport,
            first_buffer=index,
            num_buffers=num_buffers,
            batch_size=batch_size,
        )
        self.device = model.log_alpha.device
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.gradients_per_version = gradients_per_version  # async pacing
        # sync: the rounds this learner computes shares of (None: async). The policy delay then
        # counts rounds, which all learners agree on; async learners see versions skip and
        # count their own gradients instead.
        self.plan = plan
        self.shares_model = shares_model
        self._next_round = (-1, 0)  # sync: (incarnation, first round not yet sent)
        self._on_version: tuple[tuple[int, int], int] = ((-1, -1), 0)
        self._last_gradient_at = 0.0
        self.waiting = 0  # steps spent waiting for newer weights
        self.steps = 0
        self.starved = 0
        group = plan.group_of(index) if plan else 0
        self.spare = group is None  # sync: a learner beyond the plan's groups computes nothing
        subscribed = not (shares_model or self.spare)
        self._weights: Subscription[WeightsMessage] | None = (
            transport.subscribe(Channel.WEIGHTS, group) if subscribed else None
        )

    def update(self) -> None:
        if self._weights is None:
            return
        received = self._weights.drain()
        if not received:
            return
        latest = received[-1]
        if (latest.incarnation, latest.version) > (self.model.incarnation, self.model.version):
            groups = {g: wire_tensor(v) for g, v in latest.groups.items()}  # of the model's sizes
            self.model.load_weights(groups, latest.version, latest.incarnation)

    def step(self) -> bool:
        """One batch -> one gradient message; False when no buffer had a batch to give."""
        self.update()
        if self.spare or self.model.version < 0:  # never on weights of unknown version
            return False
        round_ = self._sync_round(self.plan) if self.plan else self._async_round()
        if round_ is None:
            self.waiting += 1
            return False
        batch = self.batches.fetch()
        if batch is None:
            self.starved += 1
            return False
        step = round_ if self.plan else self.steps
        grads = compute_gradients(self.model, self._to_torch(batch), self.generator, step=step)
        self.transport.publish(Channel.GRADIENTS, self._message(grads, round_))
        self._sent(round_)
        return True

    def _sync_round(self, plan: RoundPlan) -> int | None:
        """This learner's next round, if the weights it holds may compute it; None: wait."""
        incarnation, after = self._next_round
        after = after if incarnation == self.model.incarnation else 0
        round_ = plan.next_round(self.index, after, self.model.version)
        if self.shares_model:  # its shares reach the owner by reference: none is ever lost
            return round_ if round_ == self.model.version else None
        if round_ is None and self._pace_expired():  # resend: a share may have been lost
            round_ = plan.newest_round(self.index, self.model.version)
        return round_

    def _async_round(self) -> int | None:
        """The held version, unless this learner sent its gradients on it already."""
        weights = (self.model.incarnation, self.model.version)
        done_on, count = self._on_version
        if done_on == weights and count >= self.gradients_per_version:
            return None if not self._pace_expired() else self.model.version
        return self.model.version

    def _sent(self, round_: int) -> None:
        weights = (self.model.incarnation, self.model.version)
        done_on, count = self._on_version
        self._on_version = (weights, count + 1 if done_on == weights else 1)
        self._next_round = (self.model.incarnation, round_ + 1)
        self._last_gradient_at = self.clock()
        self.steps += 1

    @property
    def rejected(self) -> int:
        """Batches refused as not of the size asked for."""
        return self.batches.rejected

    def _pace_expired(self) -> bool:
        """No newer weights for a while: the owner may have dropped our gradients, so go on
        rather than wait for a version that will not come."""
        return self.clock() - self._last_gradient_at > PACE_TIMEOUT_S

    def _to_torch(self, batch: Batch[np.ndarray]) -> Batch[torch.Tensor]:
        return Batch(*(torch.from_numpy(np.ascontiguousarray(x)).to(self.device) for x in batch))

    def _message(self, grads: Gradients[torch.Tensor], round_: int) -> Gradients[np.ndarray]:
        on_host = grads.map(lambda t: t.detach().cpu().numpy())
        return dataclasses.replace(on_host, learner=self.index, round=round_)
