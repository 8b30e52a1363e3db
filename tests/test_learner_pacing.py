"""Learners pace themselves: one gradient per weight version, unless the owner goes quiet."""

from __future__ import annotations

import numpy as np
import torch

from pabal.algo.dsac import DSACModel
from pabal.config import AlgoConfig
from pabal.messages import Batch, BatchReply
from pabal.roles import learner as learner_module
from pabal.roles.learner import LearnerRole
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


def make_learner() -> tuple[LearnerRole, object]:
    transport = InProcTransport()
    model = DSACModel(
        3, torch.tensor([-1.0]), torch.tensor([1.0]), AlgoConfig(hidden_layers=1, hidden_units=8)
    )
    batch = Batch(*(np.zeros(s, np.float32) for s in [(4, 3), (4, 1), (4,), (4, 3), (4,)]))
    transport.serve(Channel.BATCH, 0, lambda req: BatchReply(batch))
    grads = transport.subscribe(Channel.GRADIENTS)
    return LearnerRole(0, model, transport, num_buffers=1, batch_size=4, seed=0), grads


def test_waits_for_newer_weights(monkeypatch):
    learner, grads = make_learner()
    now = [100.0]
    monkeypatch.setattr(learner_module.time, "monotonic", lambda: now[0])
    assert learner.step() and not learner.step()  # second gradient on the same version waits
    assert learner.waiting == 1 and len(grads.drain()) == 1
    learner.model.version += 1  # newer weights arrived
    assert learner.step()


def test_goes_on_when_the_owner_is_quiet(monkeypatch):
    learner, grads = make_learner()
    now = [100.0]
    monkeypatch.setattr(learner_module.time, "monotonic", lambda: now[0])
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
