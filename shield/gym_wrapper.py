"""Gymnasium glue for the shield: a wrapper that shields every step, and an evaluation policy.

The env must expose `env.unwrapped.world() -> World` describing the scene before the step, and
`controls(action)` / `command(controls)` translating its actions to [a_x, delta] in the
physical units of `pabal.shield.dynamics` and back (as `pabal/OnRampMerge-v0` does). Kept
apart from `pabal.shield` so that the shield itself never imports gymnasium.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, SupportsFloat, cast

import gymnasium as gym
import numpy as np

from pabal.shield.core import SafetyShield, ShieldResult, Status
from pabal.shield.world import World


class ShieldableEnv(Protocol):
    """What the wrapped env's `unwrapped` must provide (as `pabal/OnRampMerge-v0` does)."""

    def world(self) -> World: ...

    def controls(self, action: np.ndarray) -> np.ndarray: ...

    def command(self, controls: np.ndarray) -> np.ndarray: ...


def step_info(result: ShieldResult, proposed: np.ndarray) -> dict[str, Any]:
    """The per-step record the wrapper puts in `info["shield"]`."""
    return {
        "status": result.status.value,
        "intervened": result.status is not Status.UNCHANGED,
        "proposed_action": proposed,
        "action": result.action,
        "max_violation": result.max_violation,
        "n_active": result.n_active,
        "iterations": result.iterations,
        "solve_ms": result.solve_ms,
    }


class ShieldWrapper(gym.Wrapper):
    """Replaces each action by the one that commands `shield.correct(world, controls).action`.

    `info["shield"]` holds the step's record (see `step_info`; its actions are [a_x, delta]);
    when an episode ends it also holds `episode_interventions` and `episode_infeasible`.
    `metrics()` gives the shield's cumulative `shield/*` counters and latencies for logging.
    Without a `shield`, it uses `SafetyShield(footprint=True)`: `pabal/OnRampMerge-v0` judges
    collisions and road departures on the vehicles' rectangles, which the paper's L/6 circles
    do not cover.
    """

    def __init__(self, env: gym.Env, shield: SafetyShield | None = None) -> None:
        super().__init__(env)
        self.shield = shield if shield is not None else SafetyShield(footprint=True)
        self._episode_interventions = 0
        self._episode_infeasible = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        self._episode_interventions = self._episode_infeasible = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        base = cast(ShieldableEnv, self.env.unwrapped)
        proposed = base.controls(np.asarray(action, dtype=np.float64))
        result = self.shield.correct(base.world(), proposed)
        self._episode_interventions += result.status is not Status.UNCHANGED
        self._episode_infeasible += result.status is Status.INFEASIBLE
        safe = base.command(result.action).astype(self.action_space.dtype)
        obs, reward, terminated, truncated, info = self.env.step(safe)
        record = step_info(result, proposed)
        if terminated or truncated:
            record["episode_interventions"] = self._episode_interventions
            record["episode_infeasible"] = self._episode_infeasible
        return obs, reward, terminated, truncated, {**info, "shield": record}

    def metrics(self) -> dict[str, float]:
        """The shield's cumulative `shield/*` metrics."""
        return self.shield.metrics()


def shielded_policy(
    mean_action: Callable[[Any], np.ndarray], env: gym.Env, shield: SafetyShield
) -> Callable[[Any], np.ndarray]:
    """Algorithm 1's online application: a* = E[pi(a|s)], then the shield's safe action.

    `mean_action` maps an observation to the policy's mean action; the returned callable maps
    an observation of `env` (the current step) to the action to apply. For envs that are not
    wrapped in `ShieldWrapper`; `shield.metrics()` has the counters.
    """

    def act(obs: Any) -> np.ndarray:
        base = cast(ShieldableEnv, env.unwrapped)
        a_star = base.controls(np.asarray(mean_action(obs), dtype=np.float64))
        return base.command(shield.correct(base.world(), a_star).action)

    return act
