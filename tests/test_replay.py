"""Replay ring buffer and the sample-to-insert ratio limiter."""

from __future__ import annotations

import numpy as np
import pytest

from pabal import builder
from pabal.messages import UNLIMITED_CREDIT, BatchRequest, TransitionChunk
from pabal.replay import ReplayBuffer
from pabal.roles.buffer import BufferRole, SampleToInsertRatio
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


def chunk(start: int, n: int, obs_dim: int = 3, act_dim: int = 2) -> TransitionChunk:
    ids = np.arange(start, start + n, dtype=np.float32)
    return TransitionChunk(
        actor=0,
        obs=np.repeat(ids[:, None], obs_dim, 1),
        action=np.repeat(ids[:, None], act_dim, 1),
        reward=ids,
        next_obs=np.repeat(ids[:, None] + 0.5, obs_dim, 1),
        terminated=(ids % 7 == 0).astype(np.uint8),
        truncated=(ids % 5 == 0).astype(np.uint8),
    )


def test_wrap_around_keeps_the_newest():
    buf = ReplayBuffer(10, 3, 2)
    buf.add(chunk(0, 7))
    buf.add(chunk(7, 7))
    assert len(buf) == 10 and buf.inserted == 14 and buf.cursor == 4
    assert sorted(buf.reward.tolist()) == list(range(4, 14))
    # every stored row is internally consistent after wrapping
    assert np.all(buf.obs[:, 0] == buf.reward)
    assert np.all(buf.next_obs[:, 0] == buf.reward + 0.5)
    assert np.all(buf.terminated == (buf.reward % 7 == 0))
    assert np.all(buf.truncated == (buf.reward % 5 == 0))


def test_chunk_larger_than_capacity():
    buf = ReplayBuffer(4, 3, 2)
    buf.add(chunk(0, 11))
    assert sorted(buf.reward.tolist()) == [7, 8, 9, 10] and buf.inserted == 11


def test_sample_is_uniform_over_filled_part():
    buf = ReplayBuffer(100, 3, 2)
    buf.add(chunk(0, 20))
    batch = buf.sample(20_000, np.random.default_rng(0))
    assert set(np.unique(batch.reward).tolist()) == set(range(20))
    counts = np.bincount(batch.reward.astype(int))
    assert counts.min() > 800 and counts.max() < 1200
    assert batch.terminated.dtype == np.float32
    assert np.all(batch.obs[:, 0] == batch.reward)


def test_empty_sample_raises():
    with pytest.raises(ValueError):
        ReplayBuffer(4, 3, 2).sample(1, np.random.default_rng())


@pytest.mark.parametrize(("obs_dim", "act_dim"), [(3, 1), (56, 2), (376, 17)])
def test_memory_per_transition_within_10_percent_of_raw(obs_dim, act_dim):
    buf = ReplayBuffer(1000, obs_dim, act_dim)
    raw = 4 * (2 * obs_dim + act_dim + 1 + 2)  # obs, next obs, action, reward, two flags
    assert buf.nbytes / 1000 <= 1.1 * raw


def test_state_round_trip():
    buf = ReplayBuffer(10, 3, 2)
    buf.add(chunk(0, 13))
    other = ReplayBuffer(10, 3, 2)
    other.restore(buf.state())
    assert other.cursor == buf.cursor and other.inserted == buf.inserted
    assert np.array_equal(other.obs, buf.obs)


def test_ratio_limiter_tracks_samples_per_insert():
    limiter = SampleToInsertRatio(samples_per_insert=4, min_size=10, tolerance=8)
    assert not limiter.can_sample(inserted=9, sampled=0, n=1)
    assert limiter.can_sample(inserted=10, sampled=0, n=8)  # tolerance allows a small lead
    assert not limiter.can_sample(inserted=10, sampled=0, n=9)
    assert limiter.can_sample(inserted=12, sampled=8, n=8)  # 2 inserts earn 8 samples
    assert limiter.insert_credit(inserted=0, sampled=0) == 12  # 10 to the minimum, 2 of slack
    assert limiter.insert_credit(inserted=12, sampled=0) == 0  # 8 samples owed: the tolerance
    assert limiter.insert_credit(inserted=12, sampled=8) == 2  # 8 samples earn 2 inserts
    assert limiter.insert_credit(inserted=20, sampled=0) == 0  # never negative


def test_ratio_limiter_disabled_only_checks_min_size():
    limiter = SampleToInsertRatio(samples_per_insert=None, min_size=5, tolerance=1)
    assert not limiter.can_sample(4, 0, 1)
    assert limiter.can_sample(5, 10**9, 256)
    assert limiter.insert_credit(10**9, 0) == UNLIMITED_CREDIT


@pytest.mark.parametrize("size", [-1, 0, 17])
def test_buffer_never_sees_a_batch_size_no_learner_asks_for(tiny, size):
    """A negative size would crash the sampler, a huge one exhaust memory: a request outside
    1..algo.batch_size (16) is refused and counted before the buffer sees it."""
    transport = InProcTransport(scope=builder.scope(tiny()))
    replay = ReplayBuffer(100, 3, 1)
    BufferRole(0, replay, SampleToInsertRatio(None, 1, 1.0), transport, seed=0)
    replay.add(chunk(0, 4, act_dim=1))
    assert transport.request(Channel.BATCH, 0, BatchRequest(batch_size=size))() is None
    assert transport.counters() == {"rejected/batch": 1, "wire_error/meaning": 1}
    reply = transport.request(Channel.BATCH, 0, BatchRequest(batch_size=16))()
    assert reply.batch is not None and len(reply.batch.reward) == 16
