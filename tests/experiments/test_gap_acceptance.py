"""The gap-acceptance baseline: the gap rule on built worlds, closed-loop driving on the bicycle
model alone, bounded actions on random worlds, and outcomes on the real env."""

from __future__ import annotations

import collections
import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pabal.env  # noqa: F401  (registers the env)
from pabal.env import ENV_ID
from pabal.env.geometry import corner_points, on_road
from pabal.env.network import RoadGeometry
from pabal.experiments.gap_acceptance import (
    GapAcceptanceController,
    GapAcceptanceParams,
    critical_lag,
    gap_acceptable,
    lane_gaps,
)
from pabal.shield.dynamics import ACTION_HIGH, ACTION_LOW, BicycleParams, bicycle_step
from pabal.shield.world import World

G = RoadGeometry()
P = GapAcceptanceParams()
LEFT, RIGHT = G.edges
EGO = (150.0, G.accel_center_y, 0.0, 25.0)  # mid acceleration lane, near mainline speed


def car(x: float, v: float, lane: float = 1) -> list[float]:
    """A car centred in `lane` (fractional lanes straddle two), heading along the mainline."""
    return [x, G.accel_right_y + (lane + 0.5) * G.lane_width, 0.0, v, 4.8, 1.8]


def world(ego=EGO, others=()) -> World:
    rows = np.array(others, dtype=np.float64).reshape(-1, 6)
    return World(np.array(ego, dtype=np.float64), 4.8, 1.8, rows, LEFT, RIGHT)


def accepts(*others, ego=EGO) -> bool:
    return gap_acceptable(world(ego, others), G, P)


# --- the gap decision ---------------------------------------------------------------------------


def test_empty_mainline_is_accepted():
    assert accepts()


def test_car_alongside_in_lane_1_is_rejected():
    assert not accepts(car(EGO[0], EGO[3]))
    assert not accepts(car(EGO[0] - 3.0, EGO[3]))  # centre behind, still overlapping


def test_fast_follower_closing_in_is_rejected_the_same_follower_at_ego_speed_is_not():
    assert not accepts(car(EGO[0] - 40.0, 35.0))
    assert accepts(car(EGO[0] - 40.0, EGO[3]))


def test_far_leader_is_accepted_a_close_slow_one_is_not():
    assert accepts(car(EGO[0] + 80.0, 20.0))
    assert not accepts(car(EGO[0] + 15.0, 15.0))


def test_only_vehicles_overlapping_lane_1_count():
    assert accepts(car(EGO[0], EGO[3], lane=2))
    assert not accepts(car(EGO[0], EGO[3], lane=1.6))  # straddling lanes 1 and 2


def test_unseen_follower_is_assumed_at_the_sensing_range():
    gaps = lane_gaps(world(), G, 1, P)
    assert math.isinf(gaps.lead)
    assert gaps.lag == pytest.approx(P.sensing_range - 2.4)
    assert gaps.lag_speed == P.unseen_speed
    # From standstill the phantom closes in at 28 m/s while the ego accelerates at merge_accel:
    # just acceptable, so a stopped ego still merges into a lane it sees empty ...
    stopped = (150.0, G.accel_center_y, 0.0, 0.0)
    assert accepts(ego=stopped)
    assert critical_lag(0.0, P.unseen_speed, P) < gaps.lag
    # ... but not in front of a real follower 60 m back at that speed.
    assert not accepts(car(150.0 - 60.0, P.unseen_speed), ego=stopped)


# --- the controller's decisions -----------------------------------------------------------------


def test_merge_starts_only_past_the_junction_and_with_room_left():
    ctl = GapAcceptanceController(G)
    ctl.act(world())
    assert ctl.merging
    for ego in [(99.0, G.accel_center_y, 0.0, 20.0), (215.0, G.accel_center_y, 0.0, 20.0)]:
        ctl.reset()
        ctl.act(world(ego))
        assert not ctl.merging


def test_collapsing_lag_aborts_only_while_still_in_the_acceleration_lane():
    threat = car(EGO[0] - 10.0, 35.0)
    ctl = GapAcceptanceController(G)
    ctl.act(world())
    assert ctl.merging
    ctl.act(world(others=[threat]))
    assert not ctl.merging
    committed = (EGO[0], G.main_right_y + 0.5, 0.1, EGO[3])
    ctl.merging = True
    ctl.act(world(committed, [threat]))
    assert ctl.merging


# --- closed loop on the bicycle model, no SUMO ----------------------------------------------------


def drive(ego, escort: bool, steps: int = 300) -> tuple[np.ndarray, bool]:
    """Run the controller on an empty road (or with a car held beside the ego in lane 1, just
    behind its centre) and return the final state and whether it met the env's success test."""
    ctl = GapAcceptanceController(G)
    state = np.array(ego, dtype=np.float64)
    for _ in range(steps):
        others = [car(state[0] - 1.0, state[3])] if escort else []
        state = bicycle_step(state, ctl.act(world(state, others)), BicycleParams())
        corners = corner_points(*state[:3], 4.8, 1.8)
        assert all(on_road(G, cx, cy) for cx, cy in corners), f"left the road at {state}"
        merged = state[0] - 2.4 > G.merge_x and min(cy for _, cy in corners) >= G.main_right_y
        if merged and abs(state[2]) <= 0.1:
            return state, True
    return state, False


RAMP_STARTS = [
    (along, offset, heading, speed)
    for along in (5.0, 20.0)
    for offset, heading in ((-0.3, -0.05), (0.3, 0.05), (0.3, -0.05))
    for speed in (10.0, 20.0)
]


@pytest.mark.parametrize(("along", "offset", "heading", "speed"), RAMP_STARTS)
def test_reaches_the_mainline_from_any_ramp_start(along, offset, heading, speed):
    x, y = G.ramp_point(along, offset)
    final, success = drive((x, y, G.ramp_angle + heading, speed), escort=False)
    assert success, final


def test_blocked_gap_stops_short_of_the_lane_end():
    final, success = drive((*G.ramp_point(10.0), G.ramp_angle, 20.0), escort=True)
    assert not success
    assert final[3] < 0.1
    assert G.accel_end_x - 25.0 < final[0] + 2.4 < G.accel_end_x
    assert final[1] == pytest.approx(G.accel_center_y, abs=0.2)


# --- actions on random worlds -------------------------------------------------------------------

finite = {"allow_nan": False, "allow_infinity": False}
rows = st.lists(
    st.tuples(
        st.floats(-150, 150, **finite),
        st.floats(-16, 1, **finite),
        st.floats(-0.5, 0.5, **finite),
        st.floats(0, 45, **finite),
        st.sampled_from([4.6, 4.8, 12.0]),
        st.sampled_from([1.8, 2.5]),
    ),
    max_size=8,
)
egos = st.tuples(
    st.floats(40, 320, **finite),
    st.floats(-25, 2, **finite),
    st.floats(-math.pi, math.pi, **finite),
    st.floats(0, 45, **finite),
)


@settings(max_examples=200, deadline=None)
@given(ego=egos, others=rows, merging=st.booleans())
def test_action_is_finite_within_bounds_and_deterministic(ego, others, merging):
    w = world(ego, [(ego[0] + dx, *rest) for dx, *rest in others])
    actions = []
    for _ in range(2):
        ctl = GapAcceptanceController(G)
        ctl.merging = merging
        actions.append(ctl.act(w))
    a = actions[0]
    assert a.shape == (2,) and a.dtype == np.float64
    assert np.all(np.isfinite(a)) and np.all(a >= ACTION_LOW) and np.all(a <= ACTION_HIGH)
    assert a.tobytes() == actions[1].tobytes()


# --- the real env -------------------------------------------------------------------------------


@pytest.mark.sumo
def test_sparse_traffic_merges_and_never_leaves_the_road():
    """10 of 10 seeds succeed when measured; the floor leaves room for SUMO version changes."""
    env = gym.make(ENV_ID, density="sparse")
    ctl = GapAcceptanceController(env.unwrapped.geometry)
    outcomes = collections.Counter()
    try:
        for seed in range(10):
            env.reset(seed=seed)
            ctl.reset()
            done = False
            while not done:
                _, _, terminated, truncated, info = env.step(ctl.act(env.unwrapped.world()))
                done = terminated or truncated
            outcomes[info["outcome"]] += 1
    finally:
        env.close()
    assert outcomes["success"] >= 8, outcomes
    assert outcomes["off_road"] == outcomes["accel_lane_end"] == 0, outcomes
