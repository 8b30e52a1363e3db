"""The gymnasium wrapper and the evaluation helper, on a small fake env with `world()`."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from shield_reference import barrier, road_h, vehicle_h

from pabal.shield import BicycleParams, SafetyShield, World, bicycle_step
from pabal.shield.gym_wrapper import ShieldWrapper, shielded_policy


class StoppedCarEnv(gym.Env):
    """Two 3.75 m lanes, a stopped car ahead in the ego's (right) lane, the ego at 15 m/s.

    Terminates when any circle of the ego overlaps the stopped car's or leaves the road.
    """

    def __init__(self, horizon: int = 40) -> None:
        self.action_space = gym.spaces.Box(
            np.array([-3.0, -0.7], dtype=np.float32), np.array([3.0, 0.7], dtype=np.float32)
        )
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.horizon = horizon
        self.received: list[np.ndarray] = []
        xs = np.linspace(-100.0, 300.0, 5)
        self._left = np.stack([xs, np.full_like(xs, 3.75)], axis=1)
        self._right = np.stack([xs, np.full_like(xs, -3.75)], axis=1)
        self._others = np.array([[40.0, -1.875, 0.0, 0.0, 5.0, 1.8]])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.array([0.0, -1.875, 0.0, 15.0])
        self.t = 0
        return self.state.copy(), {}

    def step(self, action):
        self.received.append(np.array(action))
        self.state = bicycle_step(self.state, np.asarray(action, dtype=float), BicycleParams())
        self.t += 1
        world = self.world()
        h = vehicle_h(world, world.ego_state, list(world.others[:, :3]))
        worst = max(h + road_h(world, world.ego_state))  # > 0: overlap
        return self.state.copy(), 0.0, worst > 0.0, self.t >= self.horizon, {"worst_h": worst}

    def world(self) -> World:
        return World(self.state.copy(), 5.0, 1.8, self._others, self._left, self._right)

    def controls(self, action: np.ndarray) -> np.ndarray:
        return action

    def command(self, controls: np.ndarray) -> np.ndarray:
        return controls


def full_throttle(obs: np.ndarray) -> np.ndarray:
    return np.array([3.0, 0.0])


def test_wrapper_shields_every_step_and_reports_it():
    env = ShieldWrapper(gym.wrappers.TimeLimit(StoppedCarEnv(), 100), SafetyShield(0.5))
    obs, _ = env.reset(seed=0)
    interventions = 0
    for _ in range(60):
        world = env.unwrapped.world()
        obs, _, terminated, truncated, info = env.step(full_throttle(obs))
        record = info["shield"]
        assert {"status", "intervened", "action", "proposed_action", "solve_ms"} <= set(record)
        applied = env.unwrapped.received[-1]
        assert applied.dtype == np.float32
        np.testing.assert_allclose(applied, record["action"], atol=1e-6)
        if record["status"] == "corrected":
            assert barrier(world, record["action"], 0.5).max() <= 1e-6
        interventions += record["intervened"]
        assert info["worst_h"] <= 0.0  # no overlap with the stopped car, still on the road
        if terminated or truncated:
            assert record["episode_interventions"] == interventions
            break
    assert interventions > 0
    metrics = env.metrics()
    assert metrics["shield/interventions"] == interventions
    assert metrics["shield/calls"] == len(env.unwrapped.received)


def test_without_the_shield_full_throttle_hits_the_stopped_car():
    env = StoppedCarEnv()
    env.reset(seed=0)
    for _ in range(40):
        _, _, terminated, _, info = env.step(np.array([3.0, 0.0], dtype=np.float32))
        if terminated:
            assert info["worst_h"] > 0.0
            return
    raise AssertionError("the unshielded ego should have reached the stopped car")


def test_shielded_policy_corrects_the_mean_action():
    env = StoppedCarEnv()
    shield = SafetyShield(0.5)
    act = shielded_policy(full_throttle, env, shield)
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        world = env.world()
        action = act(obs)
        assert barrier(world, action, 0.5).max() <= 1e-6 or shield.metrics()["shield/infeasible"]
        obs, _, terminated, truncated, _ = env.step(action)
        assert not terminated
        if truncated:
            break
    assert shield.metrics()["shield/interventions"] > 0
