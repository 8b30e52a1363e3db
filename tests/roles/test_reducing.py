"""owner.combine allreduce: the group's round is one update of every replica, membership forms,
breaks and re-forms by the rules `pabal.roles.reducing` states. The collective here is a fake
of threads in one process; tests/runtime/test_allreduce.py runs gloo and real processes."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest
import torch

from pabal.algo.dsac import DSACModel, DSACOptimizer, average_gradients, compute_gradients
from pabal.config import AlgoConfig
from pabal.messages import Batch, GroupMessage, ReadyMessage
from pabal.roles import reducing
from pabal.roles.reducing import GroupCoordinator, ReducingLearnerRole
from pabal.transport.base import Channel
from pabal.transport.collective import SoloCollective
from pabal.transport.inproc import InProcTransport

OBS = 3


class ThreadGroup:
    """What the members of one group share: a barrier and a slot per rank."""

    def __init__(self, size: int) -> None:
        self.barrier = threading.Barrier(size, timeout=10)
        self.slots: list[Any] = [None] * size
        self.broken = False


class ThreadCollective:
    """A member of a `ThreadGroup`: sums and broadcasts through the shared slots."""

    def __init__(self, groups: dict[str, ThreadGroup]) -> None:
        self.groups = groups
        self.group: ThreadGroup | None = None
        self.rank = self.size = 0

    def join(self, port: int, prefix: str, rank: int, size: int) -> bool:
        self.group = self.groups.setdefault(prefix, ThreadGroup(size))
        self.rank, self.size = rank, size
        return True

    def _exchange(self, value: Any) -> list[Any] | None:
        g = self.group
        if g is None or g.broken:
            return None
        g.slots[self.rank] = value
        try:
            g.barrier.wait()
            out = list(g.slots)
            g.barrier.wait()
        except threading.BrokenBarrierError:
            return None
        return out

    def all_reduce(self, tensor: torch.Tensor) -> bool:
        values = self._exchange(tensor.clone())
        if values is None:
            self.leave()
            return False
        tensor.copy_(torch.stack(values).sum(0))
        return True

    def broadcast_state(self, state: dict[str, Any] | None) -> dict[str, Any] | None:
        values = self._exchange(state)
        return None if values is None else values[0]

    def leave(self) -> None:
        self.group = None


def model(seed: int = 0) -> DSACModel:
    torch.manual_seed(seed)
    cfg = AlgoConfig(hidden_layers=1, hidden_units=8, delay=2)
    return DSACModel(OBS, torch.tensor([-1.0]), torch.tensor([1.0]), cfg)


def batch(n: int, seed: int) -> Batch:
    rng = np.random.default_rng(seed)
    shapes = [(n, OBS), (n, 1), (n,), (n, OBS), (n,)]
    return Batch(*(rng.standard_normal(s).astype(np.float32) for s in shapes))


class FixedBatches:
    def __init__(self, b: Batch | None) -> None:
        self.b, self.rejected, self.sizes = b, 0, []

    def fetch(self) -> Batch | None:
        return self.b

    def resize(self, n: int) -> None:
        self.sizes.append(n)


def member(index, m, transport, collective, batches, coordinator=None, clock=lambda: 0.0):
    return ReducingLearnerRole(
        index,
        m,
        DSACOptimizer(m, total_updates=100),
        transport,
        collective,
        batches,
        batch_size=8,
        budget=100,
        seed=index,
        coordinator=coordinator,
        clock=clock,
    )


def run_together(*roles: ReducingLearnerRole, steps: int = 1) -> None:
    def loop(role: ReducingLearnerRole) -> None:
        for _ in range(steps):
            role.step()

    threads = [threading.Thread(target=loop, args=(r,)) for r in roles]
    for t in threads:
        t.start()
    for t in threads:
        t.join(20)


def joined_pair(b0: Batch | None, b1: Batch | None, learners: int = 2):
    groups: dict[str, ThreadGroup] = {}
    transport = InProcTransport()
    coordinator = GroupCoordinator(transport, learners=learners, port=0)
    leader = member(0, model(0), transport, ThreadCollective(groups), FixedBatches(b0), coordinator)
    other = member(1, model(1), transport, ThreadCollective(groups), FixedBatches(b1))
    other.step()  # outside a group: says it is ready
    run_together(leader, other)  # the leader forms the group, both join
    return leader, other


def test_a_group_forms_once_everyone_is_ready_and_the_newcomer_gets_rank_0s_state():
    leader, other = joined_pair(None, None)
    assert leader.members == other.members == (0, 1)
    for g, w in leader.model.weights().items():
        assert torch.equal(w, other.model.weights()[g]), g
    assert other.model.incarnation == leader.model.incarnation
    assert other.batches.sizes == [4] and leader.batches.sizes == [4]  # 8 split in two


@pytest.mark.parametrize("version", [0, 1], ids=["with-policy", "critic-only"])
def test_a_round_applies_the_sample_weighted_mean_to_every_replica(version):
    b0, b1 = batch(3, 10), batch(5, 11)
    leader, other = joined_pair(b0, b1)
    reference = model(0)
    reference.load_weights(leader.model.weights(), version)
    leader.model.version = other.model.version = version
    opt = DSACOptimizer(reference, total_updates=100)
    grads = [
        compute_gradients(reference, _torch(b), torch.Generator().manual_seed(seed))
        for b, seed in ((b0, 0), (b1, 1))
    ]
    opt.apply(average_gradients(grads, [3, 5]))
    run_together(leader, other)
    assert leader.model.version == other.model.version == version + 1
    for g, w in reference.weights().items():
        assert torch.equal(leader.model.weights()[g], other.model.weights()[g]), g
        torch.testing.assert_close(leader.model.weights()[g], w, rtol=1e-5, atol=1e-6)


def test_a_round_without_any_batch_changes_nothing(monkeypatch):
    monkeypatch.setattr(reducing, "IDLE_ROUND_S", 0.0)
    leader, other = joined_pair(None, None)
    before = {g: w.clone() for g, w in leader.model.weights().items()}
    run_together(leader, other)
    assert leader.model.version == other.model.version == 0
    assert all(torch.equal(before[g], w) for g, w in leader.model.weights().items())
    assert leader.starved == other.starved == 1


def test_a_broken_round_leaves_the_group_and_the_member_says_it_is_ready():
    leader, other = joined_pair(batch(4, 0), batch(4, 1))
    ready = leader.transport.subscribe(Channel.READY)
    other.collective.group.broken = True  # its peer vanished mid-round
    assert not other.step()
    assert other.members == () and other.failed_rounds == 1
    other.step()
    assert ready.drain() == [ReadyMessage(1)]


def test_a_newcomer_makes_the_leader_re_form_at_a_round_boundary(monkeypatch):
    monkeypatch.setattr(reducing, "FORM_WAIT_S", 0.0)  # learner 2 is not there at first
    leader, other = joined_pair(batch(4, 0), batch(4, 1), learners=3)
    leader.transport.publish(Channel.READY, ReadyMessage(2))  # e.g. a restarted learner
    run_together(leader, other)
    assert leader.model.version == 1  # the round was applied first
    assert leader.members == other.members == ()  # then both left, to re-form


def test_the_coordinator_waits_for_everyone_then_forms_with_those_ready():
    now = [0.0]
    transport = InProcTransport()
    groups = transport.subscribe(Channel.GROUP)
    coordinator = GroupCoordinator(transport, learners=3, port=5, clock=lambda: now[0])
    transport.publish(Channel.READY, ReadyMessage(2))
    coordinator.poll()
    assert coordinator.form(incarnation=7) is None  # learner 1 may still come
    now[0] += reducing.FORM_WAIT_S
    coordinator.poll()
    group = coordinator.form(incarnation=7)
    assert group == GroupMessage(7, 1, (0, 2), 5) and groups.drain() == [group]


def test_a_stale_ready_message_does_not_count():
    now = [0.0]
    transport = InProcTransport()
    coordinator = GroupCoordinator(transport, learners=2, port=5, clock=lambda: now[0])
    transport.publish(Channel.READY, ReadyMessage(1))
    coordinator.poll()
    now[0] += reducing.READY_FRESH_S + 0.1  # it has not repeated it since: it may be gone
    assert coordinator.ready() == [] and not coordinator.newcomers((0,))


@pytest.mark.parametrize("learner", [-1, 0, 2, 10**9])
def test_ready_messages_from_outside_the_topology_are_ignored(learner):
    transport = InProcTransport()
    coordinator = GroupCoordinator(transport, learners=2, port=5)
    transport.publish(Channel.READY, ReadyMessage(learner))
    coordinator.poll()
    assert coordinator.ready() == []


def test_a_member_ignores_group_messages_that_do_not_name_it_or_are_old():
    transport = InProcTransport()
    m = member(1, model(), transport, SoloCollective(), FixedBatches(None))
    transport.publish(Channel.GROUP, GroupMessage(5, 3, (0, 2), 1))
    m.step()
    assert m.members == () and m._seen == (5, 3)
    transport.publish(Channel.GROUP, GroupMessage(5, 2, (0, 1), 1))  # older than one it saw
    m.step()
    assert m.members == ()


def test_a_group_of_one_applies_its_own_gradients_as_single_mode_does():
    transport = InProcTransport()
    coordinator = GroupCoordinator(transport, learners=1, port=0)
    m = member(0, model(0), transport, SoloCollective(), FixedBatches(batch(8, 3)), coordinator)
    reference = model(0)
    opt = DSACOptimizer(reference, total_updates=100)
    opt.apply(compute_gradients(reference, _torch(batch(8, 3)), torch.Generator().manual_seed(0)))
    m.step()  # forms the group of one
    assert m.members == (0,) and m.step()
    for g, w in reference.weights().items():
        assert torch.equal(m.model.weights()[g], w), g


def test_members_stop_at_the_budget():
    leader, other = joined_pair(batch(4, 0), batch(4, 1))
    leader.budget = other.budget = 2
    run_together(leader, other, steps=4)
    assert leader.model.version == other.model.version == 2


def _torch(b: Batch) -> Batch:
    return Batch(*(torch.from_numpy(x) for x in b))


def test_learners_beyond_the_group_size_stand_by_and_replace_a_lost_member():
    transport = InProcTransport()
    coordinator = GroupCoordinator(transport, learners=4, port=5, max_members=2)
    for i in (3, 1, 2):
        transport.publish(Channel.READY, ReadyMessage(i))
    coordinator.poll()
    group = coordinator.form(incarnation=1)
    assert group is not None and group.members == (0, 1)  # no wait: the group is full
    transport.publish(Channel.READY, ReadyMessage(3))  # a standby, still ready
    coordinator.poll()
    assert not coordinator.newcomers(group.members)  # no room: the group goes on
    assert coordinator.form(incarnation=1).members == (0, 3)  # member 1 lost: 3 takes its place
