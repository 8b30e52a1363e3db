"""One trial: a fresh seeded scene, one driver, one episode, the figures Table 3 needs.

A driver maps (observation, world) to the action it applies and says whether a shield changed
it; the trial records the outcome, the distance, and comfort from the applied actions and the
ego's heading (mean |jerk| of a_x, mean |yaw rate|).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol, cast

import gymnasium as gym
import numpy as np

from pabal.env.merge_env import base_env
from pabal.experiments.gap_acceptance import GapAcceptanceController
from pabal.experiments.policy_file import PolicyFile
from pabal.shield import SafetyShield, Status
from pabal.shield.world import World

UNSHIELDED = "unshielded"  # the status of an action no shield saw


@dataclass(frozen=True)
class Decision:
    """The action a driver applies; for a policy, also what it proposed and what the shield
    made of it (a `Status` value, or UNSHIELDED)."""

    action: np.ndarray
    status: str = UNSHIELDED
    proposed: np.ndarray | None = None

    @property
    def intervened(self) -> bool:
        return self.status not in (UNSHIELDED, Status.UNCHANGED.value)

    @property
    def infeasible(self) -> bool:
        return self.status == Status.INFEASIBLE.value


class Driver(Protocol):
    def reset(self) -> None: ...

    def act(self, obs: np.ndarray, world: World) -> Decision: ...


class PolicyDriver:
    """A trained policy's mean action, through the shield when there is one (Algorithm 1):
    what Table 3's trials and the demonstrations drive with. `controls` maps the policy's
    action to [a_x, delta]: the env's `controls` (a policy may command wheel turns)."""

    def __init__(
        self,
        policy: PolicyFile,
        shield: SafetyShield | None,
        controls: Callable[[np.ndarray], np.ndarray],
    ) -> None:
        self.policy, self.shield, self.controls = policy, shield, controls

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray, world: World) -> Decision:
        a_star = self.controls(self.policy.mean_action(obs))
        if self.shield is None:
            return Decision(a_star, proposed=a_star)
        result = self.shield.correct(world, a_star)
        return Decision(result.action, result.status.value, a_star)


class BaselineDriver:
    """The rule-based gap-acceptance controller."""

    def __init__(self, controller: GapAcceptanceController) -> None:
        self.controller = controller

    def reset(self) -> None:
        self.controller.reset()

    def act(self, obs: np.ndarray, world: World) -> Decision:
        return Decision(self.controller.act(world))


@dataclass(frozen=True)
class TrialResult:
    method: str
    seed: int
    outcome: str
    steps: int
    sim_time: float
    distance_m: float
    mean_speed: float
    mean_abs_jerk: float
    mean_abs_yaw_rate: float
    interventions: int
    infeasible: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_trial(env: gym.Env, driver: Driver, method: str, seed: int) -> TrialResult:
    """Drive one episode of `env` reset with `seed` (the same scene for every method)."""
    base = base_env(env)
    obs, info = env.reset(seed=seed)
    driver.reset()
    accels, headings = [], [float(info["ego_state"][2])]
    interventions = infeasible = 0
    done = False
    while not done:
        decision = driver.act(obs, base.world())
        action = base.command(decision.action).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        accels.append(float(np.clip(decision.action[0], *_accel_bounds(env))))
        headings.append(float(info["ego_state"][2]))
        interventions += decision.intervened
        infeasible += decision.infeasible
        done = terminated or truncated
    dt = base.params.dt
    steps = len(accels)
    return TrialResult(
        method=method,
        seed=seed,
        outcome=info["outcome"],
        steps=steps,
        sim_time=round(steps * dt, 6),
        distance_m=float(info["distance"]),
        mean_speed=float(info["distance"]) / (steps * dt),
        mean_abs_jerk=_mean_abs_rate(accels, dt),
        mean_abs_yaw_rate=_mean_abs_rate(np.unwrap(headings).tolist(), dt),
        interventions=interventions,
        infeasible=infeasible,
    )


def _accel_bounds(env: gym.Env) -> tuple[float, float]:
    space = cast(gym.spaces.Box, env.action_space)  # the merge env's, a box
    return float(space.low[0]), float(space.high[0])


def _mean_abs_rate(values: list[float], dt: float) -> float:
    """Mean |d value / dt| over the episode; 0 when there is no change to measure."""
    if len(values) < 2:
        return 0.0
    return float(np.mean(np.abs(np.diff(np.asarray(values))))) / dt
