"""A buffer's transitions survive its process: saved every buffer.save_interval_s and on a
stop, read back by the next buffer process of the run; a damaged or foreign file is set aside
and the buffer starts empty; a fresh run starts without them."""

from __future__ import annotations

import numpy as np
import pytest

from pabal.messages import TransitionChunk
from pabal.rundir import REPLAY_DIR, RunDir
from pabal.runtime.drivers import BufferDriver
from pabal.runtime.replay_store import replay_path
from pabal.testing.damage import flip_byte
from pabal.transport.inproc import InProcTransport


def chunk(n: int, start: float = 0.0) -> TransitionChunk:
    values = start + np.arange(n, dtype=np.float32)
    return TransitionChunk(
        actor=0,
        obs=np.repeat(values[:, None], 3, axis=1),
        action=values[:, None] / 100,
        reward=-values,
        next_obs=np.repeat(values[:, None] + 1, 3, axis=1),
        terminated=np.zeros(n, np.uint8),
        truncated=np.zeros(n, np.uint8),
    )


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def filled(cfg, clock=None, n: int = 150) -> BufferDriver:
    buffer = BufferDriver(cfg, 0, InProcTransport(), **({"clock": clock} if clock else {}))
    buffer.role.replay.add(chunk(n))
    buffer.role.sampled = 96
    return buffer


def test_a_stopped_buffers_transitions_come_back_in_the_next_process(tiny, capsys) -> None:
    cfg = tiny()
    before = filled(cfg)
    before.finish(final=False)
    after = BufferDriver(cfg, 0, InProcTransport())
    old, new = before.role, after.role
    assert len(new.replay) == 150 and new.replay.inserted == 150 and new.sampled == 96
    for name in ("obs", "next_obs", "action", "reward", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(new.replay, name), getattr(old.replay, name))
    assert new.replay.cursor == old.replay.cursor
    assert "buffer 0: restored 150 transitions" in capsys.readouterr().out


def test_the_ring_comes_back_as_it_was_once_it_has_wrapped(tiny) -> None:
    cfg = tiny()
    before = filled(cfg, n=0)
    capacity = before.role.replay.capacity
    before.role.replay.add(chunk(capacity))
    before.role.replay.add(chunk(30, start=5000))  # overwrites the oldest 30
    before.finish(final=True)
    after = BufferDriver(cfg, 0, InProcTransport()).role.replay
    assert (len(after), after.cursor, after.inserted) == (capacity, 30, capacity + 30)
    assert after.reward[29] == -5029 and after.reward[30] == -30


def test_the_transitions_are_saved_every_interval(tiny) -> None:
    cfg = tiny(buffer={**tiny().buffer.model_dump(), "save_interval_s": 60.0})
    clock = Clock()
    buffer = filled(cfg, clock)
    path = replay_path(cfg, 0)
    buffer.step()
    assert not path.exists()
    clock.now = 61.0
    buffer.step()
    assert path.exists()


@pytest.mark.parametrize("damage", ["flip a byte", "another env", "truncate"])
def test_a_file_that_cannot_be_used_is_set_aside(tiny, capsys, damage) -> None:
    cfg = tiny()
    filled(cfg).finish(final=False)
    path = replay_path(cfg, 0)
    if damage == "flip a byte":
        flip_byte(path)
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:200])
    else:
        cfg = tiny(env={"id": "Pendulum-v1", "max_episode_steps": 60})
    buffer = BufferDriver(cfg, 0, InProcTransport())
    assert len(buffer.role.replay) == 0 and buffer.role.sampled == 0
    assert "starting empty" in capsys.readouterr().out
    assert not path.exists() and path.with_name(path.name + ".unused").exists()


def test_no_file_without_a_save_interval(tiny) -> None:
    cfg = tiny(buffer={**tiny().buffer.model_dump(), "save_interval_s": None})
    filled(cfg).finish(final=True)
    assert not replay_path(cfg, 0).exists()


@pytest.mark.parametrize(("resume", "kept"), [(True, True), (False, False)])
def test_a_fresh_run_starts_without_a_stopped_runs_transitions(tiny, resume, kept) -> None:
    cfg = tiny()
    filled(cfg).finish(final=True)
    root = replay_path(cfg, 0).parents[1]
    RunDir(root, resume=resume).close()
    assert (root / REPLAY_DIR).exists() == kept
