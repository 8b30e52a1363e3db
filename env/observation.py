"""The paper's 56-dimensional state s = [s_ego, veh_1..veh_8] (Section "State and action space").

s_ego = [v_e, w_e, l_e, phi_e, d_c, d_l, d_r, d_m], veh_j = [v_j, phi_j, w_j, l_j, d_x, d_y].
Each element is divided by a fixed scale so that typical values are of order 1, then clipped to
`OBS_LOW`/`OBS_HIGH`; docs/env.md lists every element with its frame, unit and scale.

Slots, in order: leader and follower in the ego's lane, in the lane to its left, in the lane to
its right, then the second leader and second follower in the lane to its left (on the ramp and
the acceleration lane that is the target lane, so the policy sees three candidate gaps there).
On the ramp the ego's lane is the cross-section's lane 0, so its left lane is mainline lane 1.

The task reading (the env's default) appends one element, index 56: how far the ego's centre
is from the end of the acceleration lane, along the mainline. The paper's 56 elements tell
nothing of it (d_m is constant along the lane), so the lane's end could not be seen.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pabal.env.geometry import RoadPosition

EGO_DIM, SLOT_DIM, N_SLOTS = 8, 6, 8
OBS_DIM = EGO_DIM + SLOT_DIM * N_SLOTS

SPEED_SCALE = 35.0  # m/s, the mainline speed limit
WIDTH_SCALE = 2.5  # m
LENGTH_SCALE = 5.0  # m
HALF_LANE = 1.875  # m, for d_c
LANE = 3.75  # m, for d_l, d_r, d_m and d_y
SENSING_RANGE = 100.0  # m, longitudinal; also the scale of d_x

_PI = math.pi
_EGO_LOW = [0.0, 0.0, 0.0, -_PI, -4.0, -2.0, -2.0, 0.0]
_EGO_HIGH = [4.0, 2.0, 4.0, _PI, 4.0, 6.0, 6.0, 8.0]
_SLOT_LOW = [0.0, -_PI, 0.0, 0.0, -1.0, -8.0]
_SLOT_HIGH = [4.0, _PI, 2.0, 4.0, 1.0, 8.0]
OBS_LOW = np.array(_EGO_LOW + _SLOT_LOW * N_SLOTS, dtype=np.float32)
OBS_HIGH = np.array(_EGO_HIGH + _SLOT_HIGH * N_SLOTS, dtype=np.float32)

LANE_END_SCALE = 100.0  # m, for the lane-end distance (index 56, task reading)
LANE_END_LOW, LANE_END_HIGH = -1.0, 3.0
TASK_OBS_LOW = np.append(OBS_LOW, np.float32(LANE_END_LOW))
TASK_OBS_HIGH = np.append(OBS_HIGH, np.float32(LANE_END_HIGH))


def lane_end_distance(accel_end_x: float, x: float) -> float:
    """Scaled, clipped (accel_end_x - x): 2 at the ramp's start, 0 at the lane's end."""
    return min(max((accel_end_x - x) / LANE_END_SCALE, LANE_END_LOW), LANE_END_HIGH)


Row = Sequence[float]  # [x, y, phi, v, length, width] of a vehicle's centre, world frame
_RANK = {0: 0, 1: 1, -1: 2}  # lane offset from the ego's lane -> own, left, right lane


def fill_slots(
    ego_x: float, ego_lane: int, main_lanes: int, others: Sequence[Row], lanes: Sequence[int]
) -> list[int]:
    """Indices into `others` for the 8 slots, -1 where a slot is empty.

    A leader's centre is ahead of the ego's centre (dx > 0) and a follower's is not; only
    vehicles within SENSING_RANGE longitudinally count. A lane outside the road gives empty slots.
    """
    ahead: list[list[tuple[float, int]]] = [[], [], []]
    behind: list[list[tuple[float, int]]] = [[], [], []]
    for j, (row, lane) in enumerate(zip(others, lanes, strict=True)):
        k = _RANK.get(lane - ego_lane)
        if k is None or not 0 <= lane <= main_lanes:
            continue
        dx = row[0] - ego_x
        if 0.0 < dx <= SENSING_RANGE:
            ahead[k].append((dx, j))
        elif -SENSING_RANGE <= dx <= 0.0:
            behind[k].append((-dx, j))
    slots = [-1] * N_SLOTS
    for k in range(3):
        if ahead[k]:
            slots[2 * k] = min(ahead[k])[1]
        if behind[k]:
            slots[2 * k + 1] = min(behind[k])[1]
    if len(ahead[1]) > 1:
        slots[6] = sorted(ahead[1])[1][1]
    if len(behind[1]) > 1:
        slots[7] = sorted(behind[1])[1][1]
    return slots


def build_observation(
    pos: RoadPosition,
    ego_state: Sequence[float],
    ego_length: float,
    ego_width: float,
    others: Sequence[Row],
    slots: Sequence[int],
    extra: Sequence[float] = (),
    bounds: tuple[np.ndarray, np.ndarray] = (OBS_LOW, OBS_HIGH),
) -> np.ndarray:
    """The scaled float32 observation, followed by `extra` (the elements a reading or an option
    adds), clipped to `bounds`.

    Empty slot: a phantom at the edge of the sensing range ([v_e, 0, 0, 0, +1 for a leader slot
    or -1 for a follower slot, 0] after scaling); zero width and length mark it as empty.
    Built as one list and converted once: it runs every step.
    """
    x, y, _, v = ego_state
    speed = v / SPEED_SCALE
    values = [
        speed,
        ego_width / WIDTH_SCALE,
        ego_length / LENGTH_SCALE,
        pos.heading,
        pos.d_c / HALF_LANE,
        pos.d_l / LANE,
        pos.d_r / LANE,
        pos.d_m / LANE,
    ]
    for k, j in enumerate(slots):
        if j < 0:
            values += (speed, 0.0, 0.0, 0.0, -1.0 if k % 2 else 1.0, 0.0)
            continue
        ox, oy, ophi, ov, length, width = others[j]
        values += (
            ov / SPEED_SCALE,
            ophi,
            width / WIDTH_SCALE,
            length / LENGTH_SCALE,
            (ox - x) / SENSING_RANGE,
            (oy - y) / LANE,
        )
    values += extra
    obs = np.array(values, dtype=np.float32)
    low, high = bounds
    np.maximum(obs, low, out=obs)
    np.minimum(obs, high, out=obs)
    return obs
