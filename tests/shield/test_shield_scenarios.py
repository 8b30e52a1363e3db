"""Hand-built scenes: braking for a stopped car, steering back from the edge, no way out."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shield_reference import barrier

from pabal.shield import ACTION_HIGH, ACTION_LOW, SafetyShield, Status, World, barrier_values
from pabal.shield import core as shield_core


def straight_road(half_width: float, y: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    xs = np.linspace(-200.0, 200.0, 9)
    return (
        np.stack([xs, np.full_like(xs, y + half_width)], axis=1),
        np.stack([xs, np.full_like(xs, y - half_width)], axis=1),
    )


def single_lane_with_stopped_car(gap: float, speed: float) -> World:
    """Ego on a 3.5 m lane at `speed`, a stopped 5 m car `gap` m ahead (bumper to bumper)."""
    left, right = straight_road(1.75)
    stopped = np.array([[5.0 + gap, 0.0, 0.0, 0.0, 5.0, 1.8]])
    return World(np.array([0.0, 0.0, 0.0, speed]), 5.0, 1.8, stopped, left, right)


def test_closing_fast_on_a_stopped_car_brakes():
    # The binding pair is the ego's front circle and the car's rear one, with h = -gap. With
    # lam = 0.5 the gap may halve in a step; at 20 m/s the ego covers 2 + 0.005 a_x m, so a
    # 3.99 m gap allows a_x <= -1: any acceleration breaks the barrier, braking keeps it.
    world = single_lane_with_stopped_car(gap=3.99, speed=20.0)
    action = np.array([2.0, 0.0])
    assert barrier(world, action, 0.5).max() > 0.0
    result = SafetyShield(0.5).correct(world, action)
    assert result.status is Status.CORRECTED
    assert result.action[0] < 0.0
    assert abs(result.action[1]) < 1e-3
    assert barrier(world, result.action, 0.5).max() <= 0.0


def test_too_close_to_brake_in_time_is_infeasible_and_brakes_fully():
    world = single_lane_with_stopped_car(gap=2.0, speed=20.0)
    shield = SafetyShield(0.5)
    action = np.array([1.0, 0.0])
    result = shield.correct(world, action)
    assert result.status is Status.INFEASIBLE
    assert result.action[0] == pytest.approx(ACTION_LOW[0])
    braking_straight = barrier(world, np.array([ACTION_LOW[0], 0.0]), 0.5).max()
    assert result.max_violation <= braking_straight < barrier(world, action, 0.5).max()
    assert shield.metrics()["shield/infeasible"] == 1


def test_the_solve_from_a_star_hands_over_once_its_qp_needs_slack(monkeypatch):
    """No action within the box meets the linearised constraints at a*: the SQP from a* stops
    after that one QP and the grid's start finds the same least violating action."""
    world = single_lane_with_stopped_car(gap=2.0, speed=20.0)
    action = np.array([1.0, 0.0])
    iterations: list[int] = []
    sqp = SafetyShield._sqp

    def counted(self, *args, **kwargs):
        iterations.append(sqp(self, *args, **kwargs))
        return iterations[-1]

    monkeypatch.setattr(SafetyShield, "_sqp", counted)
    result = SafetyShield(0.5).correct(world, action)
    monkeypatch.setattr(shield_core, "GIVE_UP_SLACK", np.inf)
    persisting = SafetyShield(0.5).correct(world, action)
    assert iterations[0] == 1 and iterations[2] > 1  # with and without handing over
    assert result.status is persisting.status is Status.INFEASIBLE
    np.testing.assert_allclose(result.action, persisting.action, atol=1e-6)


def test_a_least_violation_ends_its_sqp_once_the_steps_stop_moving_it(monkeypatch):
    """No action is safe: the SQP refining the least violating action stops after a short step
    instead of running to its iteration cap, within 1e-4 m of the violation the cap reaches."""
    world = single_lane_with_stopped_car(gap=2.0, speed=20.0)
    action = np.array([1.0, 0.0])
    result = SafetyShield(0.5).correct(world, action)
    for name in ("STEP_TOL", "MERIT_TOL", "MIN_STEP"):
        monkeypatch.setattr(shield_core, name, 0.0)
    capped = SafetyShield(0.5).correct(world, action)
    assert result.status is capped.status is Status.INFEASIBLE
    assert result.iterations <= 3 < capped.iterations
    assert result.max_violation == pytest.approx(capped.max_violation, abs=1e-4)


def test_drifting_toward_the_road_edge_steers_back():
    left, right = straight_road(5.0)
    # 1 m from the right edge, heading 0.15 rad into it at 15 m/s.
    world = World(np.array([0.0, -4.0 + 0.0, -0.15, 15.0]), 4.5, 1.8, np.zeros((0, 6)), left, right)
    action = np.array([0.0, 0.0])
    assert barrier(world, action, 0.5).max() > 0.0
    result = SafetyShield(0.5).correct(world, action)
    assert result.status is Status.CORRECTED
    assert result.action[1] > 0.01  # steers left, back onto the road
    assert barrier(world, result.action, 0.5).max() <= 0.0


def test_no_feasible_action_returns_the_least_violating_one():
    """Boxed in: overlapping a stopped car ahead on a narrow lane; no action can undo it."""
    left, right = straight_road(1.4)
    others = np.array([[4.0, 0.0, 0.0, 0.0, 5.0, 1.8]])
    world = World(np.array([0.0, 0.0, 0.0, 10.0]), 5.0, 1.8, others, left, right)
    shield = SafetyShield(0.5)
    result = shield.correct(world, np.array([0.5, 0.3]))
    assert result.status is Status.INFEASIBLE
    assert np.all(result.action >= ACTION_LOW) and np.all(result.action <= ACTION_HIGH)
    grid = np.stack(
        np.meshgrid(np.linspace(-3, 3, 13), np.linspace(-0.7, 0.7, 29)), axis=-1
    ).reshape(-1, 2)
    worst = barrier_values(world, result.action, 0.5).max()
    best_on_grid = min(barrier_values(world, a, 0.5).max() for a in grid)
    assert worst > 0.0
    assert worst <= best_on_grid + 1e-6
    assert result.max_violation == pytest.approx(barrier(world, result.action, 0.5).max())
    assert shield.metrics()["shield/infeasible"] == 1


def test_smaller_lambda_is_more_conservative():
    """A gap that lam = 1 allows to close in one step is already too small for lam = 0.1."""
    world = single_lane_with_stopped_car(gap=12.0, speed=15.0)
    action = np.array([0.0, 0.0])
    assert SafetyShield(1.0).correct(world, action).status is Status.UNCHANGED
    assert SafetyShield(0.1).correct(world, action).status is not Status.UNCHANGED


def test_vehicle_ahead_in_the_next_lane_is_passed_on_the_free_side():
    """A car cutting in from the left: the shield moves the ego away from it, not into it."""
    left, right = straight_road(5.6)
    cutting_in = np.array([[3.0, 2.3, -0.25, 20.0, 4.8, 1.8]])
    world = World(np.array([0.0, 0.0, 0.0, 20.0]), 4.8, 1.8, cutting_in, left, right)
    action = np.array([0.0, 0.2])  # steering left, towards it
    result = SafetyShield(0.5).correct(world, action)
    assert result.status is Status.CORRECTED
    assert result.action[1] < action[1] and result.action[0] < action[0]
    assert barrier(world, result.action, 0.5).max() <= 0.0


def test_a_steering_rate_limit_keeps_the_correction_within_reach():
    """The env's `steer_rate` narrows the wheel angles the ego can reach this step
    (`World.reachable`): the shield steers back as far as that allows and no farther."""
    left, right = straight_road(5.0)
    ego = np.array([0.0, -4.0, -0.15, 15.0])
    free = World(ego, 4.5, 1.8, np.zeros((0, 6)), left, right)
    unlimited = SafetyShield(0.5).correct(free, np.zeros(2))
    reach = (np.array([-3.0, -0.02]), np.array([3.0, 0.02]))
    limited = SafetyShield(0.5).correct(dataclasses.replace(free, reachable=reach), np.zeros(2))
    assert unlimited.action[1] > 0.02  # without the limit it steers back harder
    assert limited.action[1] == pytest.approx(0.02, abs=1e-9)
    assert np.all(limited.action >= reach[0] - 1e-12) and np.all(limited.action <= reach[1] + 1e-12)
