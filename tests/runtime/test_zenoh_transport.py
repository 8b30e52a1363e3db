"""The Zenoh transport over a real router on loopback."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from pabal.messages import Batch, BatchReply, BatchRequest, EpisodeMessage, WeightsMessage
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.wire import encode

pytestmark = pytest.mark.zenoh


def wait_for(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.01)


def test_publish_subscribe_round_trip(client):
    a, b = client(sender="a"), client(sender="b")
    sub = b.subscribe(Channel.EPISODES)
    wait_for(lambda: a.wanted(Channel.EPISODES))
    for i in range(5):
        a.publish(Channel.EPISODES, EpisodeMessage(0, i, float(i), 1))
    got: list = []
    wait_for(lambda: got.extend(sub.drain()) or len(got) == 5)
    assert [m.env_steps for m in got] == list(range(5))


def test_weights_keep_only_the_newest(client):
    a, b = client(sender="a"), client(sender="b")
    sub = b.subscribe(Channel.WEIGHTS)
    wait_for(lambda: a.wanted(Channel.WEIGHTS))
    for v in range(20):
        a.publish(Channel.WEIGHTS, WeightsMessage(0, v, {"policy": np.full(4, v, np.float32)}))
    time.sleep(0.3)
    got = sub.drain()
    assert len(got) == 1 and got[0].version == 19


def test_request_reply_and_nobody_home(client):
    server, asker = client(sender="buffer-0"), client(sender="learner-0")
    served = []

    def handler(req: BatchRequest) -> BatchReply:
        served.append(req.batch_size)
        return BatchReply(Batch(*(np.zeros((req.batch_size, 2), np.float32) for _ in range(5))))

    server.serve(Channel.BATCH, 0, handler)
    time.sleep(0.3)
    stop = threading.Event()

    def pump() -> None:
        while not stop.is_set():
            server.pump()
            time.sleep(0.001)

    pumper = threading.Thread(target=pump)
    pumper.start()
    try:
        reply = asker.request(Channel.BATCH, 0, BatchRequest(4))()
        assert reply is not None and reply.batch.obs.shape == (4, 2) and served == [4]
        assert asker.request(Channel.BATCH, 7, BatchRequest(4))() is None  # no such buffer
    finally:
        stop.set()
        pumper.join()


def test_garbage_and_foreign_runs_are_counted_not_delivered(client):
    a, b = client(sender="a"), client(sender="b")
    foreign = client(run="other-run", sender="x")
    sub = b.subscribe(Channel.EPISODES)
    wait_for(lambda: a.wanted(Channel.EPISODES))
    key = keys.key("test-run", Channel.EPISODES)
    a._publisher(key, Channel.EPISODES).put(b"\x00garbage")
    foreign._publisher(key, Channel.EPISODES).put(
        encode(EpisodeMessage(0, 1, 1.0, 1), "other-run", "x", 0)
    )
    a.publish(Channel.EPISODES, EpisodeMessage(0, 9, 1.0, 1))
    got: list = []
    wait_for(lambda: got.extend(sub.drain()) or len(got) == 1)
    time.sleep(0.2)
    got.extend(sub.drain())
    assert [m.env_steps for m in got] == [9]
    assert b.counters()["rejected/episodes"] == 2
