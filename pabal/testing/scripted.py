"""Scripted drivers of the merge env, one per outcome, to check what the reward ranks first.

Each driver reads the env's `World` and returns [a_x, delta]. `clean` is the gap-acceptance
rule; `late` is the same rule forbidden to start its merge before the last stretch of the
acceleration lane; the others end the episode the way their names say.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from pabal.env.merge_env import base_env
from pabal.env.network import RoadGeometry
from pabal.experiments.gap_acceptance import (
    TARGET_LANE,
    GapAcceptanceController,
    in_lane,
    pure_pursuit,
)
from pabal.shield.dynamics import ACTION_HIGH, ACTION_LOW
from pabal.shield.world import OTHER_V, OTHER_X, World

LATE_MERGE_X = 205.0  # m: `late` starts its merge only once its front is past this


class LateMerge(GapAcceptanceController):
    """Gap acceptance that waits until the front is past `LATE_MERGE_X` before merging."""

    def _decide(self, world: World) -> None:
        if self.merging or world.ego_state[0] + 0.5 * world.ego_length >= LATE_MERGE_X:
            super()._decide(world)


class LaneKeeper:
    """Follows the ramp and the acceleration lane; `target_speed` None keeps accelerating
    gently, 0 brakes to a stop; `steer` forces a wheel angle instead of following the lane;
    `ram` aims at the nearest vehicle in mainline lane 1 once past the junction."""

    def __init__(
        self,
        geometry: RoadGeometry,
        target_speed: float | None = None,
        steer: float | None = None,
        ram: bool = False,
    ) -> None:
        self.rule = GapAcceptanceController(geometry)
        self.geometry = geometry
        self.target_speed = target_speed
        self.steer = steer
        self.ram = ram

    def reset(self) -> None:
        self.rule.reset()

    def act(self, world: World) -> np.ndarray:
        g, state = self.geometry, np.asarray(world.ego_state, dtype=np.float64)
        x, _, _, v = state
        self.rule.merging = False
        delta = pure_pursuit(state, self.rule._target(state), world.params)
        accel = 1.0 if self.target_speed is None else 2.0 * (self.target_speed - v)
        if self.ram and x - 0.5 * world.ego_length >= g.merge_x:
            self.rule.merging = True
            delta = pure_pursuit(state, self.rule._target(state), world.params)
            others = world.others[in_lane(g, world.others, TARGET_LANE)]
            if len(others):  # hold the x of the nearest vehicle in lane 1
                row = others[np.argmin(np.abs(others[:, OTHER_X] - x))]
                accel = 2.0 * (row[OTHER_X] - x) + 2.0 * (row[OTHER_V] - v)
        if self.steer is not None:
            delta = self.steer
        return np.clip(np.array([accel, delta]), ACTION_LOW, ACTION_HIGH)


Driver = GapAcceptanceController | LaneKeeper


def drivers(geometry: RoadGeometry) -> dict[str, Callable[[], Driver]]:
    """Driver factories by name, in the order a reward should rank them (best first; the
    failures after `late` in no particular order)."""
    return {
        "clean": lambda: GapAcceptanceController(geometry),
        "late": lambda: LateMerge(geometry),
        "lane_end": lambda: LaneKeeper(geometry),
        "stop": lambda: LaneKeeper(geometry, target_speed=0.0),
        "off_road": lambda: LaneKeeper(geometry, steer=-0.3),
        "collide": lambda: LaneKeeper(geometry, ram=True),
    }


@dataclass(frozen=True)
class Drive:
    outcome: str
    discounted: float
    undiscounted: float
    steps: int


def drive(env: gym.Env, driver: Driver, seed: int, gamma: float = 0.99) -> Drive:
    """One episode of `driver` on scene `seed`, with its discounted return."""
    env.reset(seed=seed)
    driver.reset()
    base = base_env(env)
    discounted, total, weight, steps, done = 0.0, 0.0, 1.0, 0, False
    info: dict[str, Any] = {}
    while not done:
        action = driver.act(base.world()).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        discounted += weight * float(reward)
        total += float(reward)
        weight *= gamma
        steps += 1
        done = terminated or truncated
    return Drive(str(info["outcome"]), discounted, total, steps)


INTENDED = {
    "clean": "success",
    "late": "success",
    "lane_end": "accel_lane_end",
    "stop": "timeout",
    "off_road": "off_road",
    "collide": "collision",
}


def ranking(
    reading: str, safety: bool, scenes: range, density: str = "medium"
) -> dict[str, tuple[float, int]]:
    """Per driver: the mean discounted return over the scenes where it ended as its name says
    (`INTENDED`), and how many those were."""
    env = gym.make("pabal/OnRampMerge-v0", density=density, reading=reading, safety_reward=safety)
    try:
        out = {}
        for name, make in drivers(base_env(env).geometry).items():
            runs = [drive(env, make(), seed) for seed in scenes]
            hits = [r.discounted for r in runs if r.outcome == INTENDED[name]]
            out[name] = (float(np.mean(hits)) if hits else float("nan"), len(hits))
        return out
    finally:
        env.close()
