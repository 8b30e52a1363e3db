"""What the drivers add around their roles: the policy versions the owner sends at once, and the
evaluator's last evaluation."""

from __future__ import annotations

from pabal.runtime import drivers
from pabal.runtime.drivers import EvaluatorDriver, OwnerDriver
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


def evaluator_and_owner(tiny, episodes: int):
    """An evaluator scoring every 10 versions, the owner it hears, and what it publishes."""
    cfg = tiny(eval={"interval_updates": 10, "episodes": episodes, "best_of": 1})
    transport = InProcTransport()
    evaluations = transport.subscribe(Channel.EVAL)
    return EvaluatorDriver(cfg, 0, transport), OwnerDriver(cfg, 0, transport), evaluations


def test_a_stopping_evaluator_scores_a_policy_that_crossed_a_point_first(tiny):
    evaluator, owner, evaluations = evaluator_and_owner(tiny, episodes=1)
    assert not evaluator.step()  # holds version 0: nothing to score
    owner.model.version = 10
    owner.role.publish_policy()  # the stop comes before the evaluator's next step
    evaluator.finish()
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
    evaluator.finish()  # completes the evaluation of 20 that the stop interrupted
    assert [(e.version, len(e.returns)) for e in evaluations.drain()] == [(20, 3)]
