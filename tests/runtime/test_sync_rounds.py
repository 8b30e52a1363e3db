"""Sync rounds with the real drivers over the in-process transport: learners stepped in any
order take their own rounds, and the owner applies every round in order without dropping a
share."""

from __future__ import annotations

import random

import pytest

from pabal.runtime.drivers import ActorDriver, BufferDriver, LearnerDriver, OwnerDriver, host
from pabal.transport.base import Channel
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


@pytest.mark.parametrize("rounds_in_flight", [1, 2])
def test_the_owners_learner_computes_every_round_on_the_newest_weights(tiny, rounds_in_flight):
    """Hosted beside the owner (`drivers.host`), learner 0 shares the owner's model and is
    stepped after it: it computes on the owner's current version, never an older copy, and
    no weights are sent to it."""
    cfg = tiny(
        topology={"actors": 1, "buffers": 1, "learners": 2},
        owner={"rounds_in_flight": rounds_in_flight},
        buffer={"samples_per_insert": None},
        budget={"updates": 100_000, "env_steps": None},
    )
    transport = InProcTransport()
    buffer = BufferDriver(cfg, 0, transport)
    actor = ActorDriver(cfg, 0, transport)
    other = LearnerDriver(cfg, 1, transport)
    owner, hosted = host(cfg, [("owner", 0), ("learner", 0)], transport, restarts=0)
    assert hosted.role.model is owner.model and not transport.wanted(Channel.WEIGHTS, 0)
    while len(buffer.role.replay) < cfg.buffer.min_fill:
        buffer.step()
        actor.step()
    computed_on: list[tuple[int, int]] = []  # (the owner's version then, the gradient's)
    inbox = transport.subscribe(Channel.GRADIENTS)
    for _ in range(60):
        other.step()
        owner.step()
        current = owner.role.version
        hosted.step()
        computed_on += [(current, g.version) for g in inbox.drain() if g.learner == 0]
    assert owner.role.version >= 20 and owner.role.stale_dropped == 0
    assert len(computed_on) >= 10 and all(now == used for now, used in computed_on)
