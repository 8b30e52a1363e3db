"""The classic rule-based merge: keep to the acceleration lane until the gap in the target lane is
acceptable, then change lanes.

`GapAcceptanceController` drives the ego of `pabal/OnRampMerge-v0` from the env's `World` alone
(plain numpy, deterministic), as the baseline the paper's introduction names for DSAC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import gymnasium as gym
import numpy as np

from pabal.env.geometry import lane_of, ramp_coords, wrap_angle
from pabal.env.merge_env import base_env
from pabal.env.network import RoadGeometry
from pabal.env.observation import SENSING_RANGE
from pabal.shield.dynamics import ACTION_HIGH, ACTION_LOW, BicycleParams
from pabal.shield.world import OTHER_LENGTH, OTHER_V, OTHER_WIDTH, OTHER_X, OTHER_Y, World

TARGET_LANE = 1  # mainline lane 1, the rightmost, next to the acceleration lane
IDM_EXPONENT = 4.0


@dataclass(frozen=True)
class GapAcceptanceParams:
    """Rule parameters (m, s, m/s, m/s²), tuned on the env's sparse, medium and dense traffic.

    A gap in lane 1 is accepted when the bumper-to-bumper lead gap is at least
    `lead_gap + lead_headway * v_ego + max(0, v_ego - v_lead)² / (2 ego_decel)` and the lag gap
    at least `lag_gap + lag_headway * v_lag + max(0, v_lag - v_ego)² / (2 lag_decel)`: the faster
    vehicle of the pair can shed the speed difference braking moderately and then keep a
    headway. 0.6 s is the shortest headway any driver of the fleet keeps by choice (the
    aggressive type's tau), so the ego never asks for less than the traffic accepts; a longer lag
    headway left yielding followers, which hold 15-20 m behind a waiting ego, unaccepted. An
    empty lag within the sensing range counts as a vehicle just beyond it at the fleet's mean
    desired speed: what the ego cannot see may be there.

    The lookahead is short while keeping a lane, so pure pursuit cuts the ramp's bend at the
    junction by little, and long for the lane change, which it keeps gentle (heading below
    0.25 rad). The braking profile to the lane's end is as gentle as IDM's comfortable
    deceleration: braking early keeps the ego moving while gaps pass, and it stops `end_margin`
    short of the end, where a lane change from standstill still fits in `merge_room`.
    """

    lead_gap: float = 6.0
    lead_headway: float = 0.6
    ego_decel: float = 2.5
    lag_gap: float = 8.0
    lag_headway: float = 0.6
    lag_decel: float = 3.0
    merge_accel: float = 2.5  # the ego's own acceleration during a merge, closing the speed gap
    abort_factor: float = 0.5  # abort while the lag gap is below this share of the critical one
    unseen_speed: float = 28.0
    sensing_range: float = SENSING_RANGE
    merge_time: float = 2.0  # s of travel a lane change needs before the acceleration lane ends
    merge_room: float = 15.0  # m it needs on top of that, at any speed
    target_speed: float = 27.0  # IDM desired speed, just under the mainline's mean 28 m/s
    max_accel: float = 2.5  # IDM a
    comfort_decel: float = 2.0  # IDM b
    min_gap: float = 2.0  # IDM s0
    headway: float = 1.2  # IDM T
    end_decel: float = 2.0  # deceleration of the braking profile to the lane's end
    end_gain: float = 2.0  # 1/s, how hard the speed is held to that profile
    end_margin: float = 18.0  # m the front stops short of the end: more than merge_room
    lookahead_time: float = 0.5  # s: pure pursuit lookahead per m/s of speed, keeping a lane
    merge_lookahead_time: float = 1.0  # s: the same during the lane change
    lookahead_min: float = 6.0
    lookahead_max: float = 25.0


class Gaps(NamedTuple):
    """Bumper-to-bumper gaps (m) to the leader and follower in a lane and their speeds (m/s);
    an absent leader is an infinite gap, an absent follower a phantom at the sensing range."""

    lead: float
    lead_speed: float
    lag: float
    lag_speed: float


def in_lane(g: RoadGeometry, others: np.ndarray, lane: int) -> np.ndarray:
    """Mask of the vehicles whose lateral extent overlaps `lane`'s band: a vehicle straddling
    two lanes (SUMO's sublane model) occupies both."""
    half = 0.5 * (g.lane_width + others[:, OTHER_WIDTH])
    return np.abs(others[:, OTHER_Y] - g.lane_center_y(lane)) < half


def lane_gaps(world: World, g: RoadGeometry, lane: int, params: GapAcceptanceParams) -> Gaps:
    """The gaps around the ego's longitudinal position in `lane`, projected onto the x axis."""
    x, _, _, v = world.ego_state
    others = world.others[in_lane(g, world.others, lane)]
    half = 0.5 * world.ego_length
    ahead = others[others[:, OTHER_X] >= x]
    behind = others[others[:, OTHER_X] < x]
    lead, lead_speed = math.inf, float(v)
    if len(ahead):
        row = ahead[np.argmin(ahead[:, OTHER_X])]
        lead = row[OTHER_X] - 0.5 * row[OTHER_LENGTH] - (x + half)
        lead_speed = row[OTHER_V]
    lag, lag_speed = params.sensing_range - half, params.unseen_speed
    if len(behind):
        row = behind[np.argmax(behind[:, OTHER_X])]
        lag = x - half - (row[OTHER_X] + 0.5 * row[OTHER_LENGTH])
        lag_speed = row[OTHER_V]
    return Gaps(float(lead), float(lead_speed), float(lag), float(lag_speed))


def critical_lead(v: float, v_lead: float, p: GapAcceptanceParams) -> float:
    """Smallest acceptable lead gap: the ego closing in on a slower leader brakes at
    `ego_decel` and then keeps `lead_headway` behind it."""
    return p.lead_gap + p.lead_headway * v + max(0.0, v - v_lead) ** 2 / (2 * p.ego_decel)


def critical_lag(v: float, v_lag: float, p: GapAcceptanceParams) -> float:
    """Smallest acceptable lag gap: a faster follower braking at `lag_decel` while the ego
    accelerates at `merge_accel` sheds the speed difference, and then keeps `lag_headway`
    behind it. (Counting only the follower's braking asked a slow ego for more than the sensing
    range, so it never merged into a lane it saw empty, and timed out.)"""
    closing = 2 * (p.lag_decel + p.merge_accel)
    return p.lag_gap + p.lag_headway * v_lag + max(0.0, v_lag - v) ** 2 / closing


def gap_acceptable(world: World, g: RoadGeometry, params: GapAcceptanceParams) -> bool:
    """Whether both gaps in the target lane exceed their critical values."""
    v = max(float(world.ego_state[3]), 0.0)
    gaps = lane_gaps(world, g, TARGET_LANE, params)
    return gaps.lead >= critical_lead(v, gaps.lead_speed, params) and gaps.lag >= critical_lag(
        v, gaps.lag_speed, params
    )


def idm_accel(v: float, gap: float, v_lead: float, p: GapAcceptanceParams) -> float:
    """Intelligent Driver Model acceleration behind a leader `gap` metres ahead (inf: none)."""
    free = 1.0 - (v / p.target_speed) ** IDM_EXPONENT
    if math.isinf(gap):
        return p.max_accel * free
    wanted = p.min_gap + max(
        0.0, v * p.headway + v * (v - v_lead) / (2 * math.sqrt(p.max_accel * p.comfort_decel))
    )
    return p.max_accel * (free - (wanted / max(gap, 0.1)) ** 2)


def pure_pursuit(state: np.ndarray, target: np.ndarray, bike: BicycleParams) -> float:
    """Front wheel angle that puts the ego's centre on the circular arc through `target`."""
    x, y, phi, _ = state
    dx, dy = target[0] - x, target[1] - y
    alpha = wrap_angle(math.atan2(dy, dx) - phi)
    curvature = 2.0 * math.sin(alpha) / max(math.hypot(dx, dy), 1e-6)
    beta = math.asin(min(max(curvature * bike.lr, -0.99), 0.99))
    return math.atan(math.tan(beta) * (bike.lf + bike.lr) / bike.lr)


class GapAcceptanceDemonstrator:
    """The rule as a training warm-up (`buffer.demonstrator`): it drives the actor's env for
    the first `buffer.warmup_steps`, so the replay starts with merges instead of crashes."""

    def __init__(self) -> None:
        self.controller: GapAcceptanceController | None = None

    def reset(self) -> None:
        if self.controller is not None:
            self.controller.reset()

    def act(self, env: gym.Env, obs: np.ndarray) -> np.ndarray:
        merge_env = base_env(env)
        if self.controller is None or self.controller.geometry is not merge_env.geometry:
            self.controller = GapAcceptanceController(merge_env.geometry)
        return self.controller.act(merge_env.world()).astype(np.float32)


class GapAcceptanceController:
    """Gap-acceptance merge controller for `pabal/OnRampMerge-v0`.

    Lateral: pure pursuit on the kinematic bicycle, along the ramp's centreline and then the
    acceleration lane's centre; while merging, along mainline lane 1's centre, which also
    straightens the ego to within the success heading. Longitudinal: IDM towards
    `target_speed` behind the leader in the ego's lane and the one in lane 1 (the ego does not
    pass lane 1's traffic on the right, so it drops in behind a car beside it rather than
    racing it to the lane's end), capped before a merge by a braking profile that stops the ego
    short of the acceleration lane's end: stopping there (a timeout) is the conservative way
    out.

    A merge starts once the ego's rear is past the junction, there is room left to finish it
    (`merge_time` of travel plus `merge_room`) and both gaps in lane 1 are acceptable (see
    `GapAcceptanceParams`). It is abandoned, back to the acceleration lane, when the lag gap
    falls below `abort_factor` of its critical value while the ego's centre is still in the
    acceleration lane; the lower threshold keeps the decision from flickering.
    """

    def __init__(
        self, geometry: RoadGeometry, *, params: GapAcceptanceParams | None = None
    ) -> None:
        self.geometry = geometry
        self.params = params or GapAcceptanceParams()
        self.merging = False

    def reset(self) -> None:
        """Forget the merge decision: a new episode starts on the ramp."""
        self.merging = False

    def act(self, world: World) -> np.ndarray:
        """[a_x, delta] for this step, within the env's action bounds."""
        self._decide(world)
        state = np.asarray(world.ego_state, dtype=np.float64)
        delta = pure_pursuit(state, self._target(state), world.params)
        action = np.array([self._accel(world), delta])
        return np.clip(action, ACTION_LOW, ACTION_HIGH)

    def _decide(self, world: World) -> None:
        g, p = self.geometry, self.params
        x, y, _, v = world.ego_state
        v = max(float(v), 0.0)
        if self.merging:
            in_accel_lane = y < g.main_right_y
            gaps = lane_gaps(world, g, TARGET_LANE, p)
            collapsed = gaps.lag < p.abort_factor * critical_lag(v, gaps.lag_speed, p)
            self.merging = not (in_accel_lane and collapsed)
            return
        past_junction = x - 0.5 * world.ego_length >= g.merge_x
        room = g.accel_end_x - (x + 0.5 * world.ego_length) >= v * p.merge_time + p.merge_room
        self.merging = past_junction and room and gap_acceptable(world, g, p)

    def _target(self, state: np.ndarray) -> np.ndarray:
        """Pure pursuit's lookahead point on the reference path."""
        g, p = self.geometry, self.params
        x, y, _, v = state
        time = p.merge_lookahead_time if self.merging else p.lookahead_time
        ahead = min(max(time * v, p.lookahead_min), p.lookahead_max)
        along, _ = ramp_coords(g, x, y)
        if along + ahead <= g.ramp_length:
            return g.ramp_point(along + ahead)
        lane_y = g.lane_center_y(TARGET_LANE if self.merging else 0)
        if along < g.ramp_length:
            return np.array([g.merge_x + along + ahead - g.ramp_length, lane_y])
        return np.array([x + ahead, lane_y])

    def _accel(self, world: World) -> float:
        g, p = self.geometry, self.params
        x, y, _, v = world.ego_state
        v = max(float(v), 0.0)
        lanes = {lane_of(g, y), TARGET_LANE}
        accel = min(self._follow(world, lane, v) for lane in lanes)
        if not self.merging:
            to_end = g.accel_end_x - p.end_margin - (x + 0.5 * world.ego_length)
            allowed = math.sqrt(2.0 * p.end_decel * max(to_end, 0.0))
            accel = min(accel, p.end_gain * (allowed - v))
        return accel

    def _follow(self, world: World, lane: int, v: float) -> float:
        gaps = lane_gaps(world, self.geometry, lane, self.params)
        return idm_accel(v, gaps.lead, gaps.lead_speed, self.params)
