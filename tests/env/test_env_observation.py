"""Observation layout, slot filling, padding and bounds on constructed states (no SUMO)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pabal.env.geometry import lane_of, road_position
from pabal.env.network import RoadGeometry
from pabal.env.observation import (
    EGO_DIM,
    N_SLOTS,
    OBS_DIM,
    OBS_HIGH,
    OBS_LOW,
    SENSING_RANGE,
    SLOT_DIM,
    build_observation,
    fill_slots,
)

G = RoadGeometry()
EGO = (150.0, -13.125, 0.0, 20.0)  # centre of the acceleration lane


def car(x, lane, v=25.0, length=4.8, width=1.8):
    return (x, G.lane_center_y(lane), 0.0, v, length, width)


def observe(ego, others):
    pos = road_position(G, ego[0], ego[1], ego[2])
    lanes = [lane_of(G, r[1]) for r in others]
    slots = fill_slots(ego[0], pos.lane, G.main_lanes, others, lanes)
    return slots, build_observation(pos, ego, 4.8, 1.8, others, slots)


def test_dimensions():
    assert OBS_DIM == 56 == EGO_DIM + N_SLOTS * SLOT_DIM
    assert OBS_LOW.shape == OBS_HIGH.shape == (56,) and np.all(OBS_LOW < OBS_HIGH)


def test_slots_from_the_acceleration_lane():
    others = [
        car(170.0, 1),  # 0: target-lane leader
        car(200.0, 1),  # 1: target-lane second leader
        car(300.0, 1),  # 2: beyond the sensing range
        car(140.0, 1),  # 3: target-lane follower
        car(100.0, 1),  # 4: target-lane second follower
        car(60.0, 1),  # 5: third follower, not observed
        car(180.0, 2),  # 6: two lanes left, not observed
    ]
    slots, _ = observe(EGO, others)
    # ego lane (no traffic), left lane, right lane (none), left second leader/follower
    assert slots == [-1, -1, 0, 3, -1, -1, 1, 4]


def test_slots_from_a_mainline_lane():
    ego = (150.0, G.lane_center_y(2), 0.0, 25.0)
    others = [car(160.0, 2), car(130.0, 2), car(155.0, 3), car(120.0, 3), car(149.0, 1)]
    slots, _ = observe(ego, others)
    assert slots == [0, 1, 2, 3, -1, 4, -1, -1]


def test_ego_elements_and_scaling():
    _, obs = observe(EGO, [])
    assert obs.dtype == np.float32 and obs.shape == (56,)
    v, w, length, phi, d_c, d_l, d_r, d_m = obs[:EGO_DIM]
    assert v == pytest.approx(20.0 / 35.0)
    assert (w, length) == pytest.approx((1.8 / 2.5, 4.8 / 5.0))
    assert (phi, d_c) == pytest.approx((0.0, 0.0))
    assert (d_l, d_r, d_m) == pytest.approx((13.125 / 3.75, 1.875 / 3.75, 1.875 / 3.75))


def test_vehicle_elements_and_padding():
    truck = (175.0, G.lane_center_y(1), 0.02, 22.0, 12.0, 2.5)
    _, obs = observe(EGO, [truck])
    slots = obs[EGO_DIM:].reshape(N_SLOTS, SLOT_DIM)
    expected = [22.0 / 35, 0.02, 2.5 / 2.5, 12.0 / 5, 25.0 / SENSING_RANGE, 3.75 / 3.75]
    assert slots[2] == pytest.approx(expected)
    for k in (0, 1, 3, 4, 5, 6, 7):
        leader = k % 2 == 0
        assert slots[k] == pytest.approx([20.0 / 35, 0, 0, 0, 1.0 if leader else -1.0, 0])


def test_extreme_values_are_clipped_into_bounds():
    ego = (150.0, -40.0, 3.0, 200.0)
    _, obs = observe(ego, [car(150.0 + 99.0, 3, v=300.0)])
    assert np.all(obs >= OBS_LOW) and np.all(obs <= OBS_HIGH)
    assert obs[0] == OBS_HIGH[0]


def test_extra_elements_follow_the_state_within_their_bounds():
    pos = road_position(G, EGO[0], EGO[1], EGO[2])
    low, high = np.append(OBS_LOW, [-1.0, -1.0]), np.append(OBS_HIGH, [3.0, 1.0])
    base = build_observation(pos, EGO, 4.8, 1.8, [], [-1] * N_SLOTS)
    obs = build_observation(pos, EGO, 4.8, 1.8, [], [-1] * N_SLOTS, (2.5, 7.0), (low, high))
    assert obs.dtype == np.float32 and obs.shape == (OBS_DIM + 2,)
    assert np.array_equal(obs[:OBS_DIM], base)
    assert obs[OBS_DIM:].tolist() == [2.5, 1.0]  # the second one clipped to its bound


vehicle = st.tuples(
    st.floats(0.0, 320.0),
    st.floats(-15.0, 0.0),
    st.floats(-0.3, 0.3),
    st.floats(0.0, 45.0),
    st.sampled_from([4.6, 4.8, 12.0]),
    st.sampled_from([1.8, 2.5]),
)


@settings(max_examples=200, deadline=None)
@given(
    ego_x=st.floats(100.0, 320.0),
    ego_y=st.floats(-16.0, 1.0),
    ego_phi=st.floats(-math.pi, math.pi),
    ego_v=st.floats(0.0, 120.0),
    others=st.lists(vehicle, max_size=30),
)
def test_observation_always_in_bounds(ego_x, ego_y, ego_phi, ego_v, others):
    slots, obs = observe((ego_x, ego_y, ego_phi, ego_v), others)
    assert np.all(obs >= OBS_LOW) and np.all(obs <= OBS_HIGH)
    used = [j for j in slots if j >= 0]
    assert len(used) == len(set(used))
    for k, j in enumerate(slots):
        if j >= 0:
            ahead = others[j][0] - ego_x > 0
            assert ahead == (k % 2 == 0)
            assert abs(others[j][0] - ego_x) <= SENSING_RANGE
