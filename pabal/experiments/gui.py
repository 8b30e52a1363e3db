"""`--gui` of `pabal demo` and `pabal replay`: the same scene driven in SUMO's own viewer.

The env runs sumo-gui over TraCI (`render_mode="human"`, real time, the view following the ego)
instead of drawing its top-down images; the episode is the one the animation would show, since
the scene, the driver and the env are the same. A display is needed ($DISPLAY; Xvfb does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

import pabal.env
from pabal.env.merge_env import base_env
from pabal.experiments.demo import DT, drive
from pabal.experiments.trials import Driver


@dataclass(frozen=True)
class Watched:
    """How the episode in sumo-gui ended."""

    outcome: str
    steps: int
    interventions: int
    screenshot: Path | None

    def describe(self) -> str:
        shot = f"; wrote {self.screenshot}" if self.screenshot else ""
        return (
            f"{self.outcome} at {self.steps * DT:.1f} s ({self.steps} steps, "
            f"{self.interventions} interventions) in sumo-gui{shot}"
        )


def watch(
    env_kwargs: dict[str, Any],
    make_driver: Callable[[gym.Env], Driver],
    seed: int,
    screenshot: Path | None = None,
) -> Watched:
    """Drive the scene `seed` in sumo-gui; save the viewer's last frame to `screenshot`.

    Raises `pabal.env.SumoError` (one line) when there is no display."""
    env = gym.make(pabal.env.ENV_ID, **{**env_kwargs, "render_mode": "human"})
    try:
        episode = drive(env, make_driver(env), seed)
        if screenshot is not None:
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            base_env(env).screenshot(screenshot.resolve())
    finally:
        env.close()
    trace = episode.trace
    return Watched(
        episode.info["outcome"], len(trace), sum(s.intervened for s in trace), screenshot
    )
