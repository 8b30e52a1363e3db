"""Flow control between buffers and actors, with the real drivers over the in-process transport."""

from __future__ import annotations

from pabal.runtime import drivers
from pabal.runtime.drivers import ActorDriver, BufferDriver
from pabal.transport.inproc import InProcTransport


def test_an_actor_waits_for_a_buffer_then_pauses_while_none_accepts(tiny, monkeypatch):
    cfg = tiny(topology={"actors": 1, "buffers": 1, "learners": 1})
    transport = InProcTransport()
    actor = ActorDriver(cfg, 0, transport)
    assert not actor.step() and actor.paused == 1  # no buffer has spoken: it may not listen
    buffer = BufferDriver(cfg, 0, transport)
    buffer.step()  # first step: says it accepts
    assert actor.step() and actor.role.env_steps == 1
    monkeypatch.setattr(buffer.role, "accepts_inserts", lambda: False)
    buffer.step()  # a change is sent at once
    assert not actor.step() and actor.paused == 2
    monkeypatch.setattr(buffer.role, "accepts_inserts", lambda: True)
    buffer.step()
    assert actor.step()


def test_a_buffer_repeats_its_state_for_actors_that_start_late(tiny, monkeypatch):
    cfg = tiny(topology={"actors": 1, "buffers": 1, "learners": 1})
    transport = InProcTransport()
    buffer = BufferDriver(cfg, 0, transport)
    clock = [0.0]
    monkeypatch.setattr(drivers.time, "monotonic", lambda: clock[0])
    buffer.step()
    late = ActorDriver(cfg, 0, transport)
    buffer.step()  # no change, not yet due: nothing sent
    assert not late.step()
    clock[0] += drivers.FLOW_INTERVAL_S + 0.01
    buffer.step()
    assert late.step()
