"""The parameter owner's rules, fast and without Zenoh: which gradients it applies, which it
drops (and counts), and when it broadcasts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pabal.algo.dsac import DSACModel, DSACOptimizer
from pabal.config import AlgoConfig
from pabal.messages import Gradients, WeightsMessage
from pabal.roles import parameter_owner
from pabal.roles.parameter_owner import ParameterOwnerRole
from pabal.roles.rounds import RoundPlan
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


def owner(
    max_staleness=2, publish_interval=1, combine="async", learners=3, rounds_in_flight=1, groups=1
):
    torch.manual_seed(0)
    cfg = AlgoConfig(hidden_layers=1, hidden_units=8)
    model = DSACModel(3, torch.tensor([-1.0]), torch.tensor([1.0]), cfg)
    model.incarnation = 7
    transport = InProcTransport()
    role = ParameterOwnerRole(
        model,
        DSACOptimizer(model, total_updates=100),
        transport,
        combine=combine,
        learners=learners,
        plan=RoundPlan(learners, rounds_in_flight, groups),
        max_staleness=max_staleness,
        publish_interval=publish_interval,
    )
    return role, transport


def gradient(role: ParameterOwnerRole, version=None, round_=None, **changes) -> Gradients:
    flat = role.model.flat
    version = role.version if version is None else version
    msg = Gradients(
        learner=0,
        incarnation=role.model.incarnation,
        version=version,
        round=version if round_ is None else round_,
        samples=64,
        critic=np.full(flat["critic"].numel(), 0.01, np.float32),
        policy=np.full(flat["policy"].numel(), 0.01, np.float32),
        log_alpha=np.zeros(1, np.float32),
        batch_mean_std=np.ones(flat["mean_std"].numel(), np.float32),
    )
    return dataclasses.replace(msg, **changes)


def test_a_fresh_gradient_is_one_update():
    role, _ = owner()
    before = role.model.flat["critic"].data.clone()
    assert role.apply(gradient(role))
    assert role.version == 1 and not torch.equal(before, role.model.flat["critic"].data)


def test_gradients_older_than_max_staleness_are_dropped_and_counted():
    role, _ = owner(max_staleness=2)
    for _ in range(3):
        role.apply(gradient(role))
    assert role.apply(gradient(role, version=1))  # 2 versions old: still taken
    assert not role.apply(gradient(role, version=1))  # now 3 old
    assert role.stale_dropped == 1 and role.version == 4


def test_a_gradient_of_a_former_owner_life_is_dropped():
    role, _ = owner()
    assert not role.apply(gradient(role, incarnation=6))
    assert role.stale_dropped == 1 and role.version == 0


@pytest.mark.parametrize(
    "change",
    [
        lambda g: {"version": 5},  # from the future of this life
        lambda g: {"round": 1},  # async: a gradient is for the version it was computed on
    ],
)
def test_gradients_the_owner_could_not_have_asked_for_are_rejected_and_counted(change):
    role, _ = owner()
    msg = gradient(role)
    assert not role.apply(dataclasses.replace(msg, **change(msg)))
    assert role.rejected == 1 and role.version == 0


def test_critic_only_gradients_leave_the_policy_alone():
    role, _ = owner()
    policy = role.model.flat["policy"].data.clone()
    assert role.apply(gradient(role, policy=None, log_alpha=None))
    assert torch.equal(policy, role.model.flat["policy"].data)


def test_weights_are_broadcast_every_publish_interval():
    role, transport = owner(publish_interval=2)
    weights = transport.subscribe(Channel.WEIGHTS, 0)
    got: list[WeightsMessage] = []
    for _ in range(4):
        role.apply(gradient(role))
        got += weights.drain()  # weights are keep-last: look after every update
    assert [w.version for w in got] == [2, 4]
    assert all(w.incarnation == 7 for w in got)


def test_the_policy_goes_to_actors_at_most_every_policy_interval():
    role, transport = owner()
    role.policy_interval_s = 0.05
    clock = [100.0]
    role.clock = lambda: clock[0]
    policy, weights = transport.subscribe(Channel.POLICY), transport.subscribe(Channel.WEIGHTS, 0)
    sent: list[int] = []
    versions: list[int] = []
    for _ in range(10):  # an update every 20 ms
        role.apply(gradient(role))
        sent += [p.version for p in policy.drain()]
        versions += [w.version for w in weights.drain()]
        clock[0] += 0.02
    assert sent == [1, 4, 7, 10]
    assert versions == list(range(1, 11))  # learners still get every version
    clock[0] += 0.01
    role.publish()  # a full republish (start-up, a quiet owner) always includes it
    assert [p.version for p in policy.drain()] == [10]


def share(
    role: ParameterOwnerRole, learner: int, value: float, samples: int = 10, **where
) -> Gradients:
    n = role.model.flat["critic"].numel()
    critic = np.full(n, value, np.float32)
    return gradient(role, learner=learner, samples=samples, critic=critic, **where)


def test_sync_applies_one_update_of_the_sample_weighted_mean_once_every_share_is_in():
    role, _ = owner(combine="sync", learners=3)
    reference, _ = owner(combine="async", learners=1)
    assert role.apply(share(role, 0, 1.0, 100))
    assert role.apply(share(role, 1, 2.0, 100))
    assert role.version == 0  # still waiting for learner 2
    assert role.apply(share(role, 2, 4.0, 50))
    assert role.version == 1
    mean = (100 * 1.0 + 100 * 2.0 + 50 * 4.0) / 250
    reference.apply(share(reference, 0, mean, 250))
    assert torch.allclose(role.model.flat["critic"].data, reference.model.flat["critic"].data)
    assert torch.allclose(role.model.flat["policy"].data, reference.model.flat["policy"].data)


def test_sync_drops_shares_of_any_older_version_and_a_repeat_replaces_a_share():
    role, _ = owner(combine="sync", learners=2, max_staleness=32)
    role.apply(share(role, 0, 1.0, 10))
    role.apply(share(role, 1, 1.0, 10))
    assert not role.apply(gradient(role, version=0, learner=0))
    assert role.stale_dropped == 1  # max_staleness is async's: sync takes the current version
    role.apply(share(role, 0, 1.0, 10))
    role.apply(share(role, 0, 5.0, 10))  # the same learner again: no second share
    assert role.version == 1 and len(role._rounds[1]) == 1


def test_a_sync_round_missing_a_learner_is_applied_after_the_timeout():
    role, _ = owner(combine="sync", learners=3)
    clock = [100.0]
    role.clock = lambda: clock[0]
    role.apply(share(role, 0, 1.0, 10))
    role.step()
    assert role.version == 0
    clock[0] += parameter_owner.ROUND_TIMEOUT_S + 0.1
    role.step()
    assert role.version == 1 and role.partial_rounds == 1


def test_a_sync_share_without_the_policy_part_the_round_has_is_rejected():
    role, _ = owner(combine="sync", learners=2)
    role.apply(share(role, 0, 1.0, 10))
    assert not role.apply(gradient(role, learner=1, policy=None, log_alpha=None))
    assert role.rejected == 1 and role.version == 0
    assert role.apply(share(role, 1, 1.0, 10)) and role.version == 1


def test_pipelined_shares_of_the_next_round_wait_for_it_and_then_apply_in_order():
    """Two rounds in flight, one learner: round 1 computed on version 0 is held until round 0
    is applied, then applied at once; a share two rounds ahead is refused."""
    role, _ = owner(combine="sync", learners=1, rounds_in_flight=2)
    assert not role.apply(share(role, 0, 1.0, version=0, round_=2))
    assert role.rejected == 1
    assert role.apply(share(role, 0, 1.0, version=0, round_=1))
    assert role.version == 0  # round 0 first
    assert role.apply(share(role, 0, 1.0, version=0, round_=0))
    assert role.version == 2 and role.stale_dropped == 0


def test_pipelined_rounds_go_to_groups_in_turn():
    """Four learners, two rounds in flight: learners 0 and 2 share the even rounds, 1 and 3
    the odd ones; a learner's share of another group's round is refused."""
    role, _ = owner(combine="sync", learners=4, rounds_in_flight=2, groups=2)
    assert not role.apply(share(role, 1, 1.0, version=0, round_=0))
    assert role.rejected == 1
    role.apply(share(role, 1, 1.0, version=0, round_=1))
    role.apply(share(role, 3, 1.0, version=0, round_=1))
    role.apply(share(role, 0, 1.0, version=0, round_=0))
    assert role.version == 0  # learner 2's share of round 0 is missing
    role.apply(share(role, 2, 1.0, version=0, round_=0))
    assert role.version == 2


def test_a_share_of_a_round_already_applied_is_stale():
    role, _ = owner(combine="sync", learners=1, rounds_in_flight=3)
    role.apply(share(role, 0, 1.0, version=0, round_=0))
    assert not role.apply(share(role, 0, 1.0, version=0, round_=0))
    assert role.stale_dropped == 1 and role.version == 1


def test_a_round_whose_whole_group_is_gone_is_skipped_after_the_timeout():
    """Learner 0 (even rounds) is gone: round 0 never gets a share, round 1 waits behind it.
    After the timeout the owner publishes the same weights as version 1 and applies round 1."""
    role, transport = owner(combine="sync", learners=2, rounds_in_flight=2, groups=2)
    groups = [transport.subscribe(Channel.WEIGHTS, g) for g in range(2)]
    clock = [100.0]
    role.clock = lambda: clock[0]
    before = role.model.flat["critic"].data.clone()
    role.apply(share(role, 1, 1.0, version=0, round_=1))
    role.step()
    assert role.version == 0
    clock[0] += parameter_owner.ROUND_TIMEOUT_S + 0.1
    role.step()
    # the skip's version 1 goes to every group; round 1's update (2) to the group it enables
    assert [[w.version for w in g.drain()] for g in groups] == [[1], [2]]
    assert role.version == 2 and role.partial_rounds == 1
    assert not torch.equal(before, role.model.flat["critic"].data)


def test_a_sync_version_goes_to_the_group_it_lets_compute_and_a_republish_to_all():
    """Three groups, three rounds in flight: version v lets group (v + 2) % 3 compute round
    v + 2, so only that group is sent v; the start-up publish reaches every group."""
    role, transport = owner(combine="sync", learners=3, rounds_in_flight=3, groups=3)
    groups = [transport.subscribe(Channel.WEIGHTS, g) for g in range(3)]
    role.publish()
    assert [[w.version for w in g.drain()] for g in groups] == [[0], [0], [0]]
    role.apply(share(role, 0, 1.0, version=0, round_=0))
    role.apply(share(role, 1, 1.0, version=0, round_=1))
    assert [[w.version for w in g.drain()] for g in groups] == [[1], [2], []]


def test_one_learner_per_round_keeps_only_rounds_in_flight_learners_busy():
    """Six learners, one per round, two rounds in flight: version v goes to the learner of
    round v + 1 alone, and a share of round 2 on version 0 is refused."""
    role, transport = owner(combine="sync", learners=6, rounds_in_flight=2, groups=6)
    learners = [transport.subscribe(Channel.WEIGHTS, g) for g in range(6)]
    assert not role.apply(share(role, 2, 1.0, version=0, round_=2))
    role.apply(share(role, 1, 1.0, version=0, round_=1))
    role.apply(share(role, 0, 1.0, version=0, round_=0))
    assert role.version == 2
    assert [[w.version for w in g.drain()] for g in learners] == [[], [], [1], [2], [], []]
