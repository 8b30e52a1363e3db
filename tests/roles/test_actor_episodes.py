"""What the actor reports of each training episode."""

from __future__ import annotations

import pytest

from pabal.builder import build_actor, make_env
from pabal.config import load_config
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport


@pytest.mark.sumo
def test_the_actor_says_which_episodes_began_at_an_exploring_start():
    cfg = load_config(
        None,
        [
            "env.id=pabal/OnRampMerge-v0",
            "env.kwargs={lane_rates: [0, 0, 0], exploring_starts: 1.0}",
            "buffer.warmup_steps=400",
        ],
    )
    transport = InProcTransport()
    episodes = transport.subscribe(Channel.EPISODES)
    actor = build_actor(cfg, 0, make_env(cfg.env), transport, num_buffers=1)
    try:
        while actor.env_steps < 400:
            actor.step()
        flags = [e.exploring_start for e in episodes.drain()]
    finally:
        actor.env.close()
    # The first episode follows the actor's seeded reset, a scene of the task; the rest explore.
    assert len(flags) >= 3 and flags[0] is False and all(flags[1:]), flags
