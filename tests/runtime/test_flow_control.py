"""Flow control between buffers and actors, with the real drivers over the in-process transport:
each actor sends a buffer at most its share of the buffer's last insert credit."""

from __future__ import annotations

import pytest

from pabal import builder
from pabal.messages import FlowMessage
from pabal.runtime import drivers
from pabal.runtime.drivers import ActorDriver, BufferDriver
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


def flow_config(tiny, actors: int = 1, buffers: int = 1):
    return tiny(
        topology={"actors": actors, "buffers": buffers, "learners": 1},
        actor={"chunk_size": 4},
    )


def steps_until_paused(actor: ActorDriver, limit: int = 1000) -> int:
    n = 0
    while actor.step():
        n += 1
        assert n < limit, "never paused"
    return n


def test_an_actor_waits_for_a_buffer_then_spends_its_credit_and_waits_again(tiny, monkeypatch):
    cfg = flow_config(tiny)
    transport = InProcTransport()
    actor = ActorDriver(cfg, 0, transport)
    assert not actor.step() and actor.paused == 1  # no buffer has spoken: it may not listen
    buffer = BufferDriver(cfg, 0, transport)
    credit = [10]
    monkeypatch.setattr(buffer.role, "insert_credit", lambda: credit[0])
    buffer.step()
    assert steps_until_paused(actor) == 10  # sent or waiting to be: exactly the credit
    credit[0] = 13  # grown, but by less than a chunk per actor: not worth a message
    buffer.step()
    assert not actor.step()
    credit[0] = 0  # ran out: said at once
    buffer.step()
    credit[0] = 5  # and back: said at once
    buffer.step()
    assert actor.role.pending == 0  # the last 2 of the 10 went as a short chunk when it paused
    assert actor.role.sent_to == [10]
    assert steps_until_paused(actor) == 5


@pytest.mark.parametrize("forged", [FlowMessage(999, 10**9), FlowMessage(-1, 10**9)])
def test_a_flow_message_for_a_buffer_that_does_not_exist_is_refused(tiny, forged):
    """Buffer 999 crashed every actor (an IndexError on its credit), buffer -1 had them send
    every transition to transitions/-1, which nobody reads: both are refused and counted, and
    the actor goes on sending to the buffer there is."""
    cfg = flow_config(tiny)
    transport = InProcTransport(scope=builder.scope(cfg))
    actor, buffer = ActorDriver(cfg, 0, transport), BufferDriver(cfg, 0, transport)
    buffer.step()
    for _ in range(20):
        transport.publish(Channel.FLOW, forged)
    for _ in range(40):
        actor.step()
        buffer.step()
    assert transport.counters() == {"rejected/flow": 20, "wire_error/meaning": 20}
    assert list(actor._granted) == [0]
    assert buffer.role.replay.inserted == actor.role.sent_to[0] > 0


def test_actors_share_a_buffers_credit(tiny, monkeypatch):
    cfg = flow_config(tiny, actors=2)
    transport = InProcTransport()
    actors = [ActorDriver(cfg, i, transport) for i in range(2)]
    buffer = BufferDriver(cfg, 0, transport)
    monkeypatch.setattr(buffer.role, "insert_credit", lambda: 16)
    buffer.step()
    assert [steps_until_paused(a) for a in actors] == [8, 8]


def test_an_actor_sends_where_credit_is_left(tiny, monkeypatch):
    cfg = flow_config(tiny, buffers=2)
    transport = InProcTransport()
    actor = ActorDriver(cfg, 0, transport)
    full, roomy = (BufferDriver(cfg, i, transport) for i in range(2))
    monkeypatch.setattr(full.role, "insert_credit", lambda: 0)
    monkeypatch.setattr(roomy.role, "insert_credit", lambda: 8)
    full.step()
    roomy.step()
    assert steps_until_paused(actor) == 8
    actor.role.flush()
    assert actor.role.sent_to == [0, 8]


def test_actors_whose_shares_are_below_a_chunk_still_fill_the_buffers(tiny):
    """Each actor's share of a buffer's credit may be smaller than a chunk: a paused actor
    sends its partial chunk, or every actor would hold one and wait for buffers that wait for
    them (seen as a 6/4/6 start-up that stopped just short of the minimum fill)."""
    cfg = tiny(
        topology={"actors": 6, "buffers": 4, "learners": 1},
        actor={"chunk_size": 64},
        buffer={"min_fill": 400, "ratio_tolerance": 1.0},
    )
    transport = InProcTransport()
    bufs = [BufferDriver(cfg, i, transport) for i in range(4)]
    acts = [ActorDriver(cfg, i, transport) for i in range(6)]
    shares = [b.role.insert_credit() / 6 for b in bufs]
    assert max(shares) < cfg.actor.chunk_size  # the case in point
    for _ in range(500):  # a deadlock stays one: fill stops short of min_fill
        for buf in bufs:
            buf.step()
        for actor in acts:
            actor.step()
        if sum(b.role.replay.inserted for b in bufs) >= cfg.buffer.min_fill:
            break
    assert sum(b.role.replay.inserted for b in bufs) >= cfg.buffer.min_fill


def test_a_buffer_repeats_its_credit_for_actors_that_start_late(tiny):
    cfg = flow_config(tiny)
    transport = InProcTransport()
    clock = [0.0]
    buffer = BufferDriver(cfg, 0, transport, clock=lambda: clock[0])
    buffer.step()
    late = ActorDriver(cfg, 0, transport)
    buffer.step()  # no change, not yet due: nothing sent
    assert not late.step()
    clock[0] += drivers.FLOW_INTERVAL_S + 0.01
    buffer.step()
    assert late.step()


@pytest.mark.parametrize(("actors", "buffers"), [(1, 1), (3, 2)])
def test_without_learners_the_warm_up_stops_at_the_minimum_fill_plus_the_tolerance(
    tiny, actors, buffers
):
    """The start-up burst is bounded however late buffers hear of inserts: actors run on the
    credit of the last message, which covers the minimum fill and the tolerance only."""
    cfg = flow_config(tiny, actors, buffers)
    transport = InProcTransport()
    bufs = [BufferDriver(cfg, i, transport) for i in range(buffers)]
    acts = [ActorDriver(cfg, i, transport) for i in range(actors)]
    for buf in bufs:
        buf.step()  # the first message; the buffers do not step again until the actors stop
    while any([a.step() for a in acts]):
        pass
    for buf in bufs:
        buf.step()
    inserted = sum(b.role.replay.inserted for b in bufs)
    b = cfg.buffer
    tolerance = builder.shard_tolerance(cfg, buffers, actors) / b.samples_per_insert
    assert inserted <= b.min_fill + buffers * tolerance
    assert inserted >= b.min_fill  # enough to start learning
