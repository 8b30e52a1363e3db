"""Learners pace themselves: async, one gradient per weight version unless the owner goes quiet;
sync, the rounds of their group that the weights they hold may compute."""

from __future__ import annotations

import numpy as np
import torch

from pabal.algo.dsac import DSACModel
from pabal.config import AlgoConfig
from pabal.messages import Batch, BatchReply
from pabal.roles import learner as learner_module
from pabal.roles.learner import LearnerRole
from pabal.roles.rounds import RoundPlan
from pabal.runtime.clock import Clock
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


def make_learner(
    index: int = 0,
    plan: RoundPlan | None = None,
    clock: Clock = lambda: 100.0,
    shares_model: bool = False,
) -> tuple[LearnerRole, object]:
    transport = InProcTransport()
    model = DSACModel(
        3, torch.tensor([-1.0]), torch.tensor([1.0]), AlgoConfig(hidden_layers=1, hidden_units=8)
    )
    batch = Batch(*(np.zeros(s, np.float32) for s in [(4, 3), (4, 1), (4,), (4, 3), (4,)]))
    transport.serve(Channel.BATCH, 0, lambda req: BatchReply(batch))
    grads = transport.subscribe(Channel.GRADIENTS)
    role = LearnerRole(
        index,
        model,
        transport,
        num_buffers=1,
        batch_size=4,
        seed=0,
        plan=plan,
        clock=clock,
        shares_model=shares_model,
    )
    return role, grads


def test_waits_for_newer_weights():
    now = [100.0]
    learner, grads = make_learner(clock=lambda: now[0])
    assert learner.step() and not learner.step()  # second gradient on the same version waits
    assert learner.waiting == 1 and len(grads.drain()) == 1
    learner.model.version += 1  # newer weights arrived
    assert learner.step()


def test_goes_on_when_the_owner_is_quiet():
    now = [100.0]
    learner, grads = make_learner(clock=lambda: now[0])
    assert learner.step() and not learner.step()
    now[0] += learner_module.PACE_TIMEOUT_S + 0.1  # no newer weights: gradients were dropped
    assert learner.step()
    assert len(grads.drain()) == 2


def test_the_policy_delay_holds_when_every_received_version_is_a_multiple_of_it():
    """Broadcast every second version (publish_interval 2, or two learners sharing the owner):
    the learner still sends policy gradients on every second of its own gradients."""
    learner, grads = make_learner()
    assert learner.model.cfg.delay == 2
    sent = []
    for version in range(0, 16, 2):
        learner.model.version = version
        assert learner.step()
        sent += grads.drain()
    assert [g.policy is not None for g in sent] == [True, False] * 4
    assert all(g.version % 2 == 0 for g in sent)


def sent_rounds(learner: LearnerRole, grads, steps: int) -> list[tuple[int, int]]:
    """(round, version computed on) of what `steps` steps sent."""
    for _ in range(steps):
        learner.step()
    return [(g.round, g.version) for g in grads.drain()]


def test_a_pipelined_learner_computes_one_round_ahead_then_waits():
    learner, grads = make_learner(plan=RoundPlan(learners=1, rounds_in_flight=2))
    assert sent_rounds(learner, grads, 3) == [(0, 0), (1, 0)]
    assert learner.waiting == 1
    learner.model.version = 1
    assert sent_rounds(learner, grads, 2) == [(2, 1)]
    learner.model.version = 3  # versions skipped: never a round already applied
    assert sent_rounds(learner, grads, 3) == [(3, 3), (4, 3)]


def test_grouped_learners_take_their_groups_rounds():
    plan = RoundPlan(learners=2, rounds_in_flight=2, groups=2)
    learner, grads = make_learner(index=1, plan=plan)
    assert sent_rounds(learner, grads, 2) == [(1, 0)]  # round 3 needs version 2
    learner.model.version = 2
    assert sent_rounds(learner, grads, 2) == [(3, 2)]


def test_the_owners_own_learner_computes_only_the_current_round():
    """In the owner's process a round computed ahead would hold the owner's thread while the
    other group's share waits to be applied, and its rounds would all be a version stale."""
    now = [100.0]
    plan = RoundPlan(learners=2, rounds_in_flight=2, groups=2)
    learner, grads = make_learner(plan=plan, clock=lambda: now[0], shares_model=True)
    assert sent_rounds(learner, grads, 2) == [(0, 0)]
    learner.model.version = 1  # round 2 is its next, allowed on version 1, but not current
    now[0] += learner_module.PACE_TIMEOUT_S + 0.1  # and no resend: its shares are never lost
    assert sent_rounds(learner, grads, 2) == []
    learner.model.version = 2
    assert sent_rounds(learner, grads, 2) == [(2, 2)]


def test_a_sync_learner_resends_its_newest_round_when_the_owner_is_quiet():
    now = [100.0]
    learner, grads = make_learner(
        plan=RoundPlan(learners=1, rounds_in_flight=1), clock=lambda: now[0]
    )
    assert sent_rounds(learner, grads, 2) == [(0, 0)]
    now[0] += learner_module.PACE_TIMEOUT_S + 0.1
    assert sent_rounds(learner, grads, 1) == [(0, 0)]


def test_a_new_owner_life_restarts_the_rounds():
    learner, grads = make_learner(plan=RoundPlan(learners=1, rounds_in_flight=1))
    learner.model.version = 5
    assert sent_rounds(learner, grads, 1) == [(5, 5)]
    learner.model.version, learner.model.incarnation = 2, learner.model.incarnation + 1
    assert sent_rounds(learner, grads, 1) == [(2, 2)]


def test_sync_learners_agree_on_the_policy_delay_by_round():
    learner, grads = make_learner(index=1, plan=RoundPlan(2, rounds_in_flight=2, groups=2))
    sent = []
    for version in range(0, 8, 2):
        learner.model.version = version
        learner.step()
        sent += grads.drain()
    assert [g.round for g in sent] == [1, 3, 5, 7]
    assert all(g.policy is None for g in sent)  # delay 2: odd rounds never move the policy
