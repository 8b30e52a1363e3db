"""Sync rounds with the real drivers over the in-process transport: learners stepped in any
order take their own rounds, and the owner applies every round in order without dropping a
share."""

from __future__ import annotations

import random

import pytest

from pabal.runtime.drivers import ActorDriver, BufferDriver, LearnerDriver, OwnerDriver
from pabal.transport.inproc import InProcTransport


@pytest.mark.parametrize(
    ("learners", "rounds_in_flight", "per_round"), [(1, 2, 1), (3, 2, 1), (4, 3, 2), (2, 1, 2)]
)
def test_learners_in_any_order_fill_every_round(tiny, learners, rounds_in_flight, per_round):
    cfg = tiny(
        topology={"actors": 1, "buffers": 1, "learners": learners},
        owner={"rounds_in_flight": rounds_in_flight, "learners_per_round": per_round},
        buffer={"samples_per_insert": None},
        budget={"updates": 100_000, "env_steps": None},
    )
    transport = InProcTransport()
    buffer = BufferDriver(cfg, 0, transport)
    actor = ActorDriver(cfg, 0, transport)
    team = [LearnerDriver(cfg, i, transport) for i in range(learners)]
    owner = OwnerDriver(cfg, 0, transport)  # publishes the first weights to every group
    while len(buffer.role.replay) < cfg.buffer.min_fill:
        buffer.step()
        actor.step()
    rng = random.Random(0)
    for _ in range(40 * learners):
        rng.choice(team).step()
        owner.step()
    r = owner.role
    assert r.version >= 10
    assert r.stale_dropped == r.rejected == r.partial_rounds == 0
    sent = sum(learner.role.steps for learner in team)
    pending = sum(len(shares) for shares in r._rounds.values())
    assert sent == r.version * per_round + pending  # every share went into its round
