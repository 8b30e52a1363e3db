"""A warm-up demonstrator drives the actor's first steps: the replay starts with its merges."""

from __future__ import annotations

import pytest

from pabal.builder import build_actor, make_env
from pabal.config import ConfigError, load_config
from pabal.messages import EpisodeMessage
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport

DEMO = "pabal.experiments.gap_acceptance:GapAcceptanceDemonstrator"


def merge_config(*sets: str):
    return load_config(
        None,
        [
            "env.id=pabal/OnRampMerge-v0",
            "buffer.warmup_actions=demonstrator",
            f"buffer.demonstrator={DEMO}",
            *sets,
        ],
    )


@pytest.mark.sumo
def test_the_rule_drives_the_warm_up_then_the_policy_does():
    cfg = merge_config("buffer.warmup_steps=600")
    transport = InProcTransport()
    episodes = transport.subscribe(Channel.EPISODES)
    actor = build_actor(cfg, 0, make_env(cfg.env), transport, num_buffers=1)
    actor.copy.version = 0  # weights "received": only the warm-up decides
    try:
        while actor.env_steps < 600:
            assert (
                actor.select_action(actor._obs) == actor.demonstrator.act(actor.env, actor._obs)
            ).all()
            actor.step()
        done: list[EpisodeMessage] = episodes.drain()
        outcomes = [e.outcome for e in done]
        assert len(outcomes) >= 4 and outcomes.count("success") >= len(outcomes) - 1, outcomes
    finally:
        actor.env.close()


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["buffer.warmup_actions=demonstrator"], "needs buffer.demonstrator"),
        ([f"buffer.demonstrator={DEMO}"], "only used with"),
        (["buffer.warmup_actions=demonstrator", "buffer.demonstrator=no colon"], "demonstrator"),
    ],
)
def test_demonstrator_settings_are_validated(sets, message):
    with pytest.raises(ConfigError, match=message):
        load_config(None, sets)


@pytest.mark.parametrize(
    ("entry_point", "message"),
    [("pabal.nowhere:Thing", "cannot load"), ("pabal.config:ROLES", "reset\\(\\) and act")],
)
def test_an_unusable_demonstrator_is_a_config_error(entry_point, message):
    cfg = merge_config(f"buffer.demonstrator={entry_point}")
    with pytest.raises(ConfigError, match=message):
        build_actor(cfg, 0, make_env(load_config(None).env), InProcTransport(), num_buffers=1)
