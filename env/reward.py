"""The paper's reward (Section "Reward function", Table 1) as pure functions of plain numbers.

Two readings of Table 1 (docs/env.md, "Reward", measures both):

* "paper", the literal one: r_g = +1000 on success, -200 on any failure (collision, leaving
  the road, the end of the acceleration lane, the 30 s timeout), otherwise r below with raw
  units everywhere.
* "task", the default: the same terms and weights, with r_task, r_safe and r_comfort on the
  quantities as the networks see them (lengths divided by the observation's scales, actions by
  their bounds; r_efficiency stays in m/s, since it is what makes standing still cost), so that
  the step rewards of an episode stay below the terminal ones (in raw units a clean merge
  collects about -700, more than its discounted +1000); r_safe a penalty only (the literal
  r_safe minus its value when nothing is near: an empty road paid +21 per step, which made not
  merging worth as much as merging); and failures that cost more than any run of step rewards
  before them (`TASK_WEIGHTS`).

The step reward is
    r = r_safe + r_task + r_efficiency + r_comfort
    r_safe       = k_s (d_safe - d_v)                                    eq. (r_safe)
    r_task       = k_t1 d_m^2 + k_t2 phi_e^2 + k_t3 d_c^2                 eq. (r_task)
    r_efficiency = k_e (v_e - v_exp)                                     eq. (r_efficiency)
    r_comfort    = k_c1 dphi_e^2 + k_c2 delta^2 + k_c3 a_x^2              eq. (r_comfort)
                   + k_dsteer (d_delta / d_delta_max)^2     (not in the paper; 0 by default)

k_e: the text calls it negative, Table 1 gives +0.5. With the linear form printed, a negative
k_e would pay the ego for driving slowly, down to standing still, which contradicts "to enhance
efficiency"; so the table's +0.5 is used (faster than v_exp earns, slower costs).

The env passes d_m = 0 on the ramp (see docs/env.md, "Reward"): there the d_m term would only
charge for time, more than a failure costs.

d_v is capped at `d_v_cap`: the formula pays in proportion to the distance of the nearest
vehicle, and without a cap an empty road would pay without bound. d_safe is the sum of the
radii of the two vehicles' covering circles (each vehicle covered by two circles of radius
sqrt((l/4)^2 + (w/2)^2), centred at +-l/4 on its axis).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from enum import Enum
from typing import Literal, NamedTuple

from pabal.shield.dynamics import ACTION_HIGH

Reading = Literal["task", "paper"]
READINGS: tuple[Reading, ...] = ("task", "paper")
ACCEL_MAX, STEER_MAX = (float(v) for v in ACTION_HIGH)  # the action bounds r_comfort divides by
# The task reading's units (env/observation.py's scales): m per unit of d_m and d_v; of d_c.
LANE_SCALE, OFFSET_SCALE = 3.75, 1.875


class Outcome(Enum):
    RUNNING = "running"
    SUCCESS = "success"
    COLLISION = "collision"
    OFF_ROAD = "off_road"
    ACCEL_LANE_END = "accel_lane_end"
    TIMEOUT = "timeout"

    @property
    def failed(self) -> bool:
        return self not in (Outcome.RUNNING, Outcome.SUCCESS)


@dataclass(frozen=True)
class RewardWeights:
    """Table 1 of the paper, the terminal rewards and the d_v cap (m)."""

    k_s: float = -3.0
    k_t1: float = -1.0
    k_t2: float = -20.0
    k_t3: float = -20.0
    k_e: float = 0.5
    v_exp: float = 15.0
    k_c1: float = -15.0
    k_c2: float = -15.0
    k_c3: float = -15.0
    success: float = 1000.0
    failure: float = -200.0  # leaving the road, the end of the acceleration lane, the timeout
    collision: float = -200.0
    d_v_cap: float = 10.0
    # Not in the paper: the applied wheel angle's change per step over the largest change
    # `steer_rate` allows, squared (so it needs `steer_rate`); 0 leaves r_comfort as Table 1's.
    k_dsteer: float = 0.0


# The task reading's terminal rewards: failures cost more than the step rewards before them can
# collect, a collision five times more, so that haste (the discount pays about 300 for a merge
# 5 s sooner) does not buy risk (docs/env.md, "Reward", measures both).
TASK_WEIGHTS = RewardWeights(failure=-1000.0, collision=-5000.0)


def default_weights(reading: Reading) -> RewardWeights:
    return TASK_WEIGHTS if reading == "task" else RewardWeights()


def resolve_weights(
    reading: Reading, weights: RewardWeights | Mapping[str, float] | None
) -> RewardWeights:
    """The reading's weights, or given ones, or the reading's with some fields replaced (a
    mapping, as a config file gives them: `reward_weights: {k_c1: -150}`)."""
    if weights is None:
        return default_weights(reading)
    if isinstance(weights, RewardWeights):
        return weights
    if not isinstance(weights, Mapping):
        raise ValueError(f"reward_weights must map weight names to numbers, got {weights!r}")
    known = {f.name for f in fields(RewardWeights)}
    unknown = sorted(set(weights) - known)
    if unknown:
        raise ValueError(f"reward_weights: unknown {unknown}; known: {sorted(known)}")
    for name, value in weights.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ValueError(f"reward_weights.{name} must be a finite number, got {value!r}")
    return replace(default_weights(reading), **{k: float(v) for k, v in weights.items()})


class RewardTerms(NamedTuple):
    """Per-term rewards of one step; step terms are 0 on a terminal step (the paper gives only
    the terminal reward there). A NamedTuple: built every step, cheaper than a dataclass."""

    safe: float
    task: float
    efficiency: float
    comfort: float
    terminal: float

    @property
    def total(self) -> float:
        return self.safe + self.task + self.efficiency + self.comfort + self.terminal

    def as_dict(self) -> dict[str, float]:
        return {
            "safe": self.safe,
            "task": self.task,
            "efficiency": self.efficiency,
            "comfort": self.comfort,
            "terminal": self.terminal,
        }


def circle_radius(length: float, width: float) -> float:
    """Radius of each of the two circles covering a length x width rectangle."""
    return math.hypot(0.25 * length, 0.5 * width)


def nearest_clearance(
    offsets: Sequence[tuple[float, float, float, float]], ego_length: float, ego_width: float
) -> tuple[float, float]:
    """(d_v, d_safe) over the observed vehicles, given as rows (dx, dy, length, width): the
    centre distance of the nearest one and the sum of its and the ego's circle radii.
    With no vehicle: (inf, twice the ego's radius)."""
    r_ego = circle_radius(ego_length, ego_width)
    if not offsets:
        return math.inf, 2.0 * r_ego
    dist, length, width = min((math.hypot(dx, dy), ln, w) for dx, dy, ln, w in offsets)
    return dist, r_ego + circle_radius(length, width)


def step_reward(
    w: RewardWeights,
    *,
    outcome: Outcome,
    d_v: float,
    d_safe: float,
    d_m: float,
    heading: float,
    d_c: float,
    speed: float,
    yaw_rate: float,
    steer: float,
    accel: float,
    steer_change: float = 0.0,
    safety: bool = True,
    reading: Reading = "task",
) -> RewardTerms:
    """Reward of one step; `safety=False` drops r_safe (the paper's ablation). `steer_change`
    is the applied wheel angle's change over the largest one allowed, in [-1, 1]."""
    if outcome is Outcome.SUCCESS:
        return RewardTerms(0.0, 0.0, 0.0, 0.0, w.success)
    if outcome is Outcome.COLLISION:
        return RewardTerms(0.0, 0.0, 0.0, 0.0, w.collision)
    if outcome.failed:
        return RewardTerms(0.0, 0.0, 0.0, 0.0, w.failure)
    near = min(d_v, w.d_v_cap)
    if reading == "paper":
        safe = w.k_s * (d_safe - near) if safety else 0.0
        task = w.k_t1 * d_m**2 + w.k_t2 * heading**2 + w.k_t3 * d_c**2
        efficiency = w.k_e * (speed - w.v_exp)
        comfort = w.k_c1 * yaw_rate**2 + w.k_c2 * steer**2 + w.k_c3 * accel**2
        comfort += w.k_dsteer * steer_change**2
        return RewardTerms(safe, task, efficiency, comfort, 0.0)
    safe = w.k_s * (w.d_v_cap - near) / LANE_SCALE if safety else 0.0
    m, c = d_m / LANE_SCALE, d_c / OFFSET_SCALE
    task = w.k_t1 * m**2 + w.k_t2 * heading**2 + w.k_t3 * c**2
    efficiency = w.k_e * (speed - w.v_exp)
    steer_n, accel_n = steer / STEER_MAX, accel / ACCEL_MAX
    comfort = w.k_c1 * yaw_rate**2 + w.k_c2 * steer_n**2 + w.k_c3 * accel_n**2
    comfort += w.k_dsteer * steer_change**2
    return RewardTerms(safe, task, efficiency, comfort, 0.0)
