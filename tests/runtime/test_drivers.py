"""What the drivers add around their roles: the policy versions the owner sends at once, the
evaluator's last evaluations, the owner's checkpoint of the roles beside it, and the clock."""

from __future__ import annotations

import pytest
import torch

from pabal.checkpoint import load_latest
from pabal.config import ConfigError
from pabal.runtime import drivers
from pabal.runtime.clock import StepClock
from pabal.runtime.drivers import EvaluatorDriver, OwnerDriver
from pabal.testing.damage import checkpoints, flip_byte
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


def test_each_evaluation_point_and_the_budget_get_their_policy_at_once(tiny, monkeypatch):
    monkeypatch.setattr(drivers, "POLICY_INTERVAL_S", 1e9)  # nothing else goes out
    cfg = tiny(eval={"interval_updates": 10, "episodes": 1, "best_of": 1}, budget={"updates": 25})
    transport = InProcTransport()
    policy = transport.subscribe(Channel.POLICY)
    owner = OwnerDriver(cfg, 0, transport)
    assert [p.version for p in policy.drain()] == [0]  # the start-up broadcast
    sent = []
    for version in range(1, 31):
        owner.model.version = version  # as if an update had been applied
        owner.role.publish(groups=[])  # what an update publishes
        owner.step()
        sent += [p.version for p in policy.drain()]
    assert sent == [10, 20, 25, 30]


def evaluator_and_owner(tiny, episodes: int, **sections):
    """An evaluator scoring every 10 versions, the owner it hears, and what it publishes."""
    cfg = tiny(eval={"interval_updates": 10, "episodes": episodes, "best_of": 1}, **sections)
    transport = InProcTransport()
    evaluations = transport.subscribe(Channel.EVAL)
    return EvaluatorDriver(cfg, 0, transport), OwnerDriver(cfg, 0, transport), evaluations


def test_a_stopping_evaluator_scores_a_policy_that_crossed_a_point_first(tiny):
    evaluator, owner, evaluations = evaluator_and_owner(tiny, episodes=1)
    assert not evaluator.step()  # holds version 0: nothing to score
    owner.model.version = 10
    owner.role.publish_policy()  # the stop comes before the evaluator's next step
    evaluator.finish(final=False)
    assert [e.version for e in evaluations.drain()] == [10]


def test_the_evaluator_plays_one_episode_per_step_on_the_policy_it_started_with(tiny):
    evaluator, owner, evaluations = evaluator_and_owner(tiny, episodes=3)
    evaluator.step()
    owner.model.version = 10
    owner.role.publish_policy()
    assert evaluator.step() and evaluator.step()  # two of the three episodes
    owner.model.version = 20
    owner.role.publish_policy()  # arrives mid-evaluation: scored next, not mixed in
    assert not evaluations.drain()
    assert evaluator.step()
    assert [(e.version, len(e.returns)) for e in evaluations.drain()] == [(10, 3)]
    evaluator.step()
    evaluator.finish(final=False)  # completes the evaluation of 20 that the stop interrupted
    assert [(e.version, len(e.returns)) for e in evaluations.drain()] == [(20, 3)]


def test_at_the_budget_the_evaluator_scores_the_newest_policy_once(tiny):
    evaluator, owner, evaluations = evaluator_and_owner(tiny, episodes=1)
    owner.model.version = 7  # the budget was env steps: no evaluation point since the start
    owner.role.publish_policy()
    evaluator.finish(final=True)
    assert [e.version for e in evaluations.drain()] == [7]
    assert evaluator.results[-1].version == 7


def test_an_interrupted_evaluator_scores_nothing_new(tiny):
    evaluator, owner, evaluations = evaluator_and_owner(tiny, episodes=1)
    owner.model.version = 7
    owner.role.publish_policy()
    evaluator.finish(final=False)
    assert evaluations.drain() == []


def test_past_a_scored_budget_the_evaluator_scores_no_more(tiny):
    """A cluster's owner runs on past the budget until it is stopped: the budget's evaluation
    was the last one."""
    evaluator, owner, evaluations = evaluator_and_owner(tiny, episodes=1, budget={"updates": 10})
    evaluator.step()
    owner.model.version = 10
    owner.role.publish_policy()
    evaluator.step()
    owner.model.version = 13
    owner.role.publish_policy()
    evaluator.finish(final=True)
    assert [e.version for e in evaluations.drain()] == [10]


def test_the_owners_checkpoint_keeps_and_restores_the_roles_beside_it(tiny):
    cfg = tiny(topology={"actors": 1, "buffers": 1, "learners": 1})
    procs = [("owner", 0), ("learner", 0), ("buffer", 0), ("actor", 0)]
    first = drivers.host(cfg, procs, InProcTransport(), 0)
    owner, learner, _, actor = first
    for _ in range(5):
        actor.role.step()
    actor.role.rng.random()
    learner.role.steps = 3
    owner.finish(final=False)
    state = load_latest(owner.directory)
    assert set(state) == {"owner", "learner", "buffer", "actor"}
    again = drivers.host(cfg, procs, InProcTransport(), 0)
    for before, after in zip(first[1:], again[1:], strict=True):
        assert after.save().keys() == before.save().keys()
    assert again[3].role.env_steps == 5 and again[1].role.steps == 3
    assert again[3].role.rng.random() == actor.role.rng.random()
    assert torch.equal(again[1].role.generator.get_state(), learner.role.generator.get_state())
    for driver in (*first, *again):
        driver.finish(final=False)


def test_an_owner_refuses_checkpoints_that_do_not_verify_instead_of_starting_over(tiny):
    """A restarted owner (a cluster restarts a crashed one) would otherwise train a second run
    into the first one's directory; the worker exits for bad input and the run stops."""
    cfg = tiny()
    owner = OwnerDriver(cfg, 0, InProcTransport())
    owner.finish(final=False)
    for path in checkpoints(owner.directory):
        flip_byte(path)
    with pytest.raises(ConfigError, match=r"cannot resume: .* checksum mismatch"):
        OwnerDriver(cfg, 0, InProcTransport())


def test_timed_rules_follow_the_clock_they_are_given(tiny):
    """A buffer repeats its flow state every FLOW_INTERVAL_S of its clock: in single mode a
    pass count, so a seed's run does not depend on how fast the machine is."""
    cfg = tiny()
    transport = InProcTransport()
    flow = transport.subscribe(Channel.FLOW)
    clock = StepClock()
    buffer = drivers.BufferDriver(cfg, 0, transport, clock=clock)
    passes = round(drivers.FLOW_INTERVAL_S / clock.pass_s)
    said = []
    for _ in range(3 * passes + 1):
        buffer.step()
        said.append(len(flow.drain()))
        clock.advance()
    assert [i for i, n in enumerate(said) if n] == [0, passes + 1, 2 * passes + 2]
