"""owner.combine allreduce: learners as one data-parallel group that reduces its gradients itself.

Each member holds a full replica of the model and its optimizer. A round: every member computes
the gradients of its share of one batch (`algo.batch_size` split over the group), the group sums
the sample-weighted shares with one all-reduce (`pabal.transport.collective`), and every member
applies the same mean as one Adam step, so the replicas stay equal and update v is single
mode's update v. No weights and no gradients go to or from the parameter owner: learner 0 runs
in the owner's process on the owner's own model and optimizer, so the owner's model is always
the group's, for the actors' policy and for checkpoints.

Membership: learner 0 forms the groups (`GroupCoordinator`). A learner outside a group says so
(`ReadyMessage`) until a `GroupMessage` names it; a new member gets rank 0's whole state (weights,
version, optimizer) when the group forms. A member that dies or stops makes the round fail for
all (the collective's timeout bounds the wait); everyone leaves and learner 0 forms the next
group from the learners that are ready. A learner that becomes ready while a group runs (a
restarted one) is let in by re-forming the group at a round boundary, which learner 0 announces
inside the reduced vector itself.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from pabal.algo.dsac import DSACModel, DSACOptimizer, compute_gradients
from pabal.algo.flat import wire_tensor
from pabal.config import batch_shares
from pabal.messages import Batch, Gradients, GroupMessage, ReadyMessage
from pabal.roles.batches import BatchSource
from pabal.runtime.clock import WALL_CLOCK, Clock
from pabal.transport.base import Channel, Subscription, Transport
from pabal.transport.collective import Collective

# A learner outside a group repeats its ReadyMessage this often.
READY_INTERVAL_S = 0.25
# After a group breaks, learner 0 waits at most this long for the others to say they are ready
# before it forms the next group with those that did.
FORM_WAIT_S = 1.0
# A ReadyMessage older than this no longer counts (its sender may have died since).
READY_FRESH_S = 1.0
# Rounds in which no member had a batch (buffers filling) are this far apart.
IDLE_ROUND_S = 0.02
# The reduced vector ends with [samples, re-form], after the gradients of these groups.
HEADER = 2
REDUCED = ("critic", "mean_std", "policy", "log_alpha")


def reduced_numel(model: DSACModel) -> int:
    """The largest vector a round reduces: every group that has gradients, and the header."""
    return sum(model.flat[g].numel() for g in REDUCED) + HEADER


class GroupCoordinator:
    """Learner 0's half of membership: who is ready, when to form the next group, whom to let in."""

    def __init__(
        self,
        transport: Transport,
        learners: int,
        port: int,
        clock: Clock = WALL_CLOCK,
        max_members: int | None = None,
    ) -> None:
        self.transport = transport
        self.learners = learners
        # Learners beyond this stand by (ready, outside the group) to replace a lost member.
        self.max_members = max_members or learners
        self.port = port
        self.clock = clock
        self.generation = 0
        self._ready_at: dict[int, float] = {}
        self._groupless_since: float | None = None
        self._inbox: Subscription[ReadyMessage] = transport.subscribe(Channel.READY)

    def poll(self) -> None:
        now = self.clock()
        for msg in self._inbox.drain():
            if 0 < msg.learner < self.learners:  # learner 0 is this process
                self._ready_at[msg.learner] = now

    def ready(self) -> list[int]:
        now = self.clock()
        return sorted(i for i, t in self._ready_at.items() if now - t <= READY_FRESH_S)

    def newcomers(self, members: tuple[int, ...]) -> bool:
        """A ready learner outside the running group, and room for it: re-form to let it in."""
        room = len(members) < self.max_members
        return room and any(i not in members for i in self.ready())

    def form(self, incarnation: int) -> GroupMessage | None:
        """The next group, once every learner is ready or FORM_WAIT_S has passed."""
        now = self.clock()
        if self._groupless_since is None:
            self._groupless_since = now
        ready = self.ready()[: self.max_members - 1]
        if len(ready) < self.max_members - 1 and now - self._groupless_since < FORM_WAIT_S:
            return None
        self.generation += 1
        group = GroupMessage(incarnation, self.generation, (0, *ready), self.port)
        self._ready_at.clear()
        self._groupless_since = None
        self.transport.publish(Channel.GROUP, group)
        return group


class ReducingLearnerRole:
    """One member of the learners' data-parallel group (see the module's docstring)."""

    def __init__(
        self,
        index: int,
        model: DSACModel,
        optimizer: DSACOptimizer,
        transport: Transport,
        collective: Collective,
        batches: BatchSource,
        *,
        batch_size: int,
        budget: int,
        seed: int,
        coordinator: GroupCoordinator | None = None,
        clock: Clock = WALL_CLOCK,
    ) -> None:
        self.index = index
        self.model = model
        self.optimizer = optimizer
        self.transport = transport
        self.collective = collective
        self.batches = batches
        self.batch_size = batch_size
        self.budget = budget
        self.coordinator = coordinator
        self.clock = clock
        self.generator = torch.Generator(device=model.log_alpha.device).manual_seed(seed)
        self.members: tuple[int, ...] = ()
        self.last_stats: dict[str, float] = {}
        self.steps = self.waiting = self.starved = self.groups_formed = self.failed_rounds = 0
        self.collective_bytes = 0  # sent by this member: a ring all-reduce's 2 (n - 1) / n
        # Seconds spent in each part of its rounds: where a round's time goes.
        self.seconds = dict.fromkeys(("fetch", "compute", "reduce", "apply"), 0.0)
        self._seen: tuple[int, int] = (-1, -1)  # newest (incarnation, generation) heard of
        self._ready_sent = -float("inf")
        self._reform_requested = False  # learner 0 said so in the last reduced vector
        self._groups: Subscription[GroupMessage] | None = (
            None if coordinator else transport.subscribe(Channel.GROUP)
        )

    @property
    def in_group(self) -> bool:
        return bool(self.members)

    def step(self) -> bool:
        if not self.in_group:
            self._find_group()
            return False
        if self.model.version >= self.budget:
            return False
        return self._round()

    # -- membership --------------------------------------------------------------------------

    def _find_group(self) -> None:
        self.waiting += 1
        group = self._next_group()
        if group is not None:
            self._join(group)
        elif self.coordinator is None and self.clock() - self._ready_sent >= READY_INTERVAL_S:
            self.transport.publish(Channel.READY, ReadyMessage(self.index))
            self._ready_sent = self.clock()

    def _next_group(self) -> GroupMessage | None:
        if self.coordinator is not None:
            self.coordinator.poll()
            return self.coordinator.form(self.model.incarnation)
        assert self._groups is not None
        newest = None
        for group in self._groups.drain():
            key = (group.incarnation, group.generation)
            if key > self._seen:
                self._seen, newest = key, group
        return newest if newest is not None and self.index in newest.members else None

    def _join(self, group: GroupMessage) -> None:
        rank, size = group.members.index(self.index), len(group.members)
        if size > 1:  # a group of one needs no collective
            prefix = f"{group.incarnation}/{group.generation}"
            if not self.collective.join(group.port, prefix, rank, size):
                return
            state = self.collective.broadcast_state(self._state() if rank == 0 else None)
            if state is None:
                return
            if rank != 0:
                self._load(state)
        self.members = group.members
        self.groups_formed += 1
        self.batches.resize(batch_shares(self.batch_size, size)[rank])

    def _leave(self) -> None:
        self.collective.leave()
        self.members = ()
        self._ready_sent = -float("inf")  # say so at once

    def _state(self) -> dict[str, Any]:
        m = self.model
        return {
            "incarnation": m.incarnation,
            "version": m.version,
            "weights": {g: w.detach().cpu() for g, w in m.weights().items()},
            "optimizer": self.optimizer.state_dict(),
        }

    def _load(self, state: dict[str, Any]) -> None:
        self.model.load_weights(state["weights"], int(state["version"]), int(state["incarnation"]))
        self.optimizer.load_state_dict(state["optimizer"])

    # -- one round ---------------------------------------------------------------------------

    def _round(self) -> bool:
        with self._timed("fetch"):
            batch = self.batches.fetch()
        if batch is None:
            self.starved += 1
        if self.coordinator is not None:
            self.coordinator.poll()
        reform = self.coordinator is not None and self.coordinator.newcomers(self.members)
        applied: bool | None
        if len(self.members) == 1:
            applied = batch is not None and self._apply_own(batch)
            self._reform_requested = reform
        else:
            applied = self._reduce_and_apply(batch, reform)
            if applied is None:
                self.failed_rounds += 1
                self._leave()
                return False
        if self._reform_requested:
            self._leave()
        elif not applied and len(self.members) > 1:
            time.sleep(IDLE_ROUND_S)  # the buffers are filling: do not spin the collective
        return applied

    def _apply_own(self, batch: Batch[np.ndarray]) -> bool:
        """A group of one applies its own gradients as they are (single mode's update)."""
        with self._timed("compute"):
            grads = compute_gradients(self.model, self._to_torch(batch), self.generator)
        self.last_stats = {**self.last_stats, **grads.stats}
        with self._timed("apply"):
            self.optimizer.apply(grads)
        self.steps += 1
        return True

    def _reduce_and_apply(self, batch: Batch[np.ndarray] | None, reform: bool) -> bool | None:
        """Sum the weighted shares over the group and apply their mean; None if the group broke,
        False if no member had a batch."""
        layout = self._layout()
        vector = torch.zeros(sum(n for _, n in layout) + HEADER, device=self.model.log_alpha.device)
        if batch is not None:
            with self._timed("compute"):
                grads = compute_gradients(self.model, self._to_torch(batch), self.generator)
            self.last_stats = {**self.last_stats, **grads.stats}
            self._pack(vector, layout, grads, grads.samples)
        vector[-1] = float(reform)
        with self._timed("reduce"):
            reduced = self.collective.all_reduce(vector)
        if not reduced:
            return None
        n = len(self.members)
        self.collective_bytes += vector.numel() * vector.element_size() * 2 * (n - 1) // n
        total, self._reform_requested = float(vector[-2]), bool(vector[-1] > 0)
        if total <= 0:
            return False
        with self._timed("apply"):
            self.optimizer.apply(self._unpack(vector / total, layout, int(total)))
        self.steps += 1
        return True

    @contextlib.contextmanager
    def _timed(self, part: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] += time.perf_counter() - start

    def _layout(self) -> list[tuple[str, int]]:
        """The groups every member reduces this round, in order: the policy and temperature
        only on the policy's steps, which all members agree on (their versions are equal)."""
        flat = self.model.flat
        groups = ["critic", "mean_std"]
        if self.model.version % self.model.cfg.delay == 0:
            groups += ["policy", "log_alpha"]
        return [(g, flat[g].numel()) for g in groups]

    def _pack(
        self, vector: torch.Tensor, layout: list[tuple[str, int]], grads: Gradients, n: int
    ) -> None:
        parts = {
            "critic": grads.critic,
            "mean_std": grads.batch_mean_std,
            "policy": grads.policy,
            "log_alpha": grads.log_alpha,
        }
        offset = 0
        for group, size in layout:
            vector[offset : offset + size] = parts[group].reshape(-1) * n
            offset += size
        vector[-2] = n

    def _unpack(self, mean: torch.Tensor, layout: list[tuple[str, int]], samples: int) -> Gradients:
        parts: dict[str, torch.Tensor] = {}
        offset = 0
        for group, size in layout:
            parts[group] = mean[offset : offset + size]
            offset += size
        return Gradients(
            learner=self.index,
            incarnation=self.model.incarnation,
            version=self.model.version,
            round=self.model.version,
            samples=samples,
            critic=parts["critic"],
            policy=parts.get("policy"),
            log_alpha=parts.get("log_alpha"),
            batch_mean_std=parts["mean_std"],
        )

    def _to_torch(self, batch: Batch[np.ndarray]) -> Batch[torch.Tensor]:
        device = self.model.log_alpha.device
        return Batch(*(wire_tensor(np.ascontiguousarray(x)).to(device) for x in batch))
