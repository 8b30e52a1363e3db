"""A process hosting several roles: by reference between them, Zenoh for everyone else."""

from __future__ import annotations

import numpy as np
import pytest

from pabal.messages import EpisodeMessage, Gradients, WeightsMessage
from pabal.transport import zenoh_transport
from pabal.transport.base import Channel
from pabal.transport.hosted import HostedTransport

from .test_zenoh_transport import wait_for

pytestmark = pytest.mark.zenoh


def gradient(learner: int) -> Gradients:
    ones = np.ones(4, np.float32)
    return Gradients(learner, 0, 0, 0, 8, ones, None, None, ones[:1], {})


def test_own_roles_get_the_object_once_and_nothing_is_packed_for_them(client, monkeypatch):
    packed: list = []
    monkeypatch.setattr(zenoh_transport, "encode", lambda m, *a: packed.append(m) or b"")
    hosted = HostedTransport(client(sender="owner-0", remote_only=True))
    inbox = hosted.subscribe(Channel.GRADIENTS)
    sent = gradient(0)
    assert hosted.wanted(Channel.GRADIENTS)
    hosted.publish(Channel.GRADIENTS, sent)
    got = inbox.drain()
    assert len(got) == 1 and got[0] is sent  # by reference: not packed, not through the router
    assert packed == []  # no subscriber elsewhere: not sent at all
    assert inbox.drain() == []  # and never a second copy from the session


def test_other_processes_still_reach_the_hosted_roles_and_hear_them(client):
    hosted = HostedTransport(client(sender="owner-0", remote_only=True))
    learner = client(sender="learner-1")
    inbox = hosted.subscribe(Channel.GRADIENTS)
    wait_for(lambda: learner.wanted(Channel.GRADIENTS))
    learner.publish(Channel.GRADIENTS, gradient(1))
    hosted.publish(Channel.GRADIENTS, gradient(0))
    got: list = []
    wait_for(lambda: got.extend(inbox.drain()) or len(got) == 2)
    assert sorted(g.learner for g in got) == [0, 1]

    actors = learner.subscribe(Channel.POLICY)  # a subscriber in another process only
    wait_for(lambda: hosted.wanted(Channel.POLICY))
    hosted.publish(Channel.POLICY, WeightsMessage(0, 3, {"policy": np.ones(4, np.float32)}))
    heard: list = []
    wait_for(lambda: heard.extend(actors.drain()) or heard)
    assert heard[0].version == 3


def test_a_message_wanted_here_and_elsewhere_goes_both_ways_once(client):
    hosted = HostedTransport(client(sender="owner-0", remote_only=True))
    monitor = client(sender="monitor")
    here, there = hosted.subscribe(Channel.EPISODES), monitor.subscribe(Channel.EPISODES)
    wait_for(lambda: hosted.remote.wanted(Channel.EPISODES))
    for i in range(3):
        hosted.publish(Channel.EPISODES, EpisodeMessage(0, i, 0.0, 1))
    far: list = []
    wait_for(lambda: far.extend(there.drain()) or len(far) == 3)
    near = here.drain()
    assert [m.env_steps for m in near] == [0, 1, 2] and [m.env_steps for m in far] == [0, 1, 2]
    assert here.drain() == []


def test_a_session_that_is_not_remote_only_hears_itself(client):
    """What remote_only prevents: a plain session delivers its own messages to itself."""
    plain = client(sender="a")
    inbox = plain.subscribe(Channel.EPISODES)
    wait_for(lambda: plain.wanted(Channel.EPISODES))
    plain.publish(Channel.EPISODES, EpisodeMessage(0, 1, 0.0, 1))
    got: list = []
    wait_for(lambda: got.extend(inbox.drain()) or got)
    assert len(got) == 1
