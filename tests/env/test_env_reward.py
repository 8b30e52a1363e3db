"""The reward's two readings on constructed numbers (no SUMO)."""

import math
from dataclasses import replace

import pytest

from pabal.env.reward import (
    TASK_WEIGHTS,
    Outcome,
    RewardWeights,
    circle_radius,
    nearest_clearance,
    resolve_weights,
    step_reward,
)

W = RewardWeights()
RUNNING = dict(
    outcome=Outcome.RUNNING,
    d_v=8.0,
    d_safe=3.0,
    d_m=0.0,
    heading=0.0,
    d_c=0.0,
    speed=15.0,
    yaw_rate=0.0,
    steer=0.0,
    accel=0.0,
    reading="paper",
)
TASK = {**RUNNING, "reading": "task"}


def test_weights_are_table_1():
    assert (W.k_s, W.k_t1, W.k_t2, W.k_t3, W.k_e, W.v_exp) == (-3, -1, -20, -20, 0.5, 15)
    assert (W.k_c1, W.k_c2, W.k_c3, W.success, W.failure) == (-15, -15, -15, 1000, -200)


def test_safety_term_sign_and_cap():
    assert step_reward(W, **RUNNING).safe == pytest.approx(-3 * (3.0 - 8.0))
    closer = step_reward(W, **{**RUNNING, "d_v": 2.0}).safe
    assert closer == pytest.approx(-3 * (3.0 - 2.0)) and closer < 0
    far = step_reward(W, **{**RUNNING, "d_v": math.inf}).safe
    assert far == pytest.approx(-3 * (3.0 - W.d_v_cap))


def test_safety_flag_drops_only_r_safe():
    with_safe = step_reward(W, **RUNNING)
    without = step_reward(W, **RUNNING, safety=False)
    assert without.safe == 0.0
    assert (without.task, without.efficiency, without.comfort) == (
        with_safe.task,
        with_safe.efficiency,
        with_safe.comfort,
    )


def test_task_efficiency_comfort_terms():
    t = step_reward(W, **{**RUNNING, "d_m": 2.0, "heading": 0.1, "d_c": 0.5, "speed": 20.0})
    assert t.task == pytest.approx(-1 * 4.0 - 20 * 0.01 - 20 * 0.25)
    assert t.efficiency == pytest.approx(0.5 * 5.0)
    c = step_reward(W, **{**RUNNING, "yaw_rate": 0.2, "steer": 0.1, "accel": 2.0})
    assert c.comfort == pytest.approx(-15 * (0.04 + 0.01 + 4.0))
    slow = step_reward(W, **{**RUNNING, "speed": 5.0})
    assert slow.efficiency == pytest.approx(-5.0)


def test_total_is_sum_of_terms():
    t = step_reward(W, **{**RUNNING, "d_m": 1.0, "accel": 1.0, "speed": 12.0})
    assert t.total == pytest.approx(t.safe + t.task + t.efficiency + t.comfort)
    assert set(t.as_dict()) == {"safe", "task", "efficiency", "comfort", "terminal"}


TERMINAL = {  # outcome -> (paper reading, task reading)
    Outcome.SUCCESS: (1000.0, 1000.0),
    Outcome.COLLISION: (-200.0, -5000.0),
    Outcome.OFF_ROAD: (-200.0, -1000.0),
    Outcome.ACCEL_LANE_END: (-200.0, -1000.0),
    Outcome.TIMEOUT: (-200.0, -1000.0),
}


@pytest.mark.parametrize("outcome", list(TERMINAL))
@pytest.mark.parametrize(
    ("reading", "weights", "column"), [("paper", W, 0), ("task", TASK_WEIGHTS, 1)]
)
def test_terminal_rewards_replace_step_terms(outcome, reading, weights, column):
    state = {**RUNNING, "reading": reading, "outcome": outcome, "d_m": 3.0, "accel": 3.0}
    t = step_reward(weights, **state)
    assert t.total == TERMINAL[outcome][column]
    assert (t.safe, t.task, t.efficiency, t.comfort) == (0.0, 0.0, 0.0, 0.0)


def test_task_safety_term_is_a_penalty_within_the_cap():
    far = step_reward(TASK_WEIGHTS, **{**TASK, "d_v": math.inf}).safe
    at_cap = step_reward(TASK_WEIGHTS, **{**TASK, "d_v": TASK_WEIGHTS.d_v_cap}).safe
    assert far == at_cap == 0.0
    near = step_reward(TASK_WEIGHTS, **{**TASK, "d_v": 3.75}).safe
    assert near == pytest.approx(-3 * (10.0 - 3.75) / 3.75)
    # the literal term minus its value with nothing near, in lane widths
    literal = step_reward(W, **{**RUNNING, "d_v": 3.75}).safe
    literal_far = step_reward(W, **{**RUNNING, "d_v": math.inf}).safe
    assert near == pytest.approx((literal - literal_far) / 3.75)


def test_task_terms_on_the_networks_scales():
    t = step_reward(
        TASK_WEIGHTS, **{**TASK, "d_m": 3.75, "heading": 0.1, "d_c": 1.875, "speed": 50.0}
    )
    assert t.task == pytest.approx(-1 - 20 * 0.01 - 20)
    assert t.efficiency == pytest.approx(0.5 * 35.0)  # m/s, as in the paper's reading
    c = step_reward(TASK_WEIGHTS, **{**TASK, "yaw_rate": 0.2, "steer": 0.35, "accel": -3.0})
    assert c.comfort == pytest.approx(-15 * (0.04 + 0.25 + 1.0))


@pytest.mark.parametrize("reading", ["task", "paper"])
def test_the_wheel_angle_change_costs_only_when_weighted(reading):
    moving = {**TASK, "reading": reading, "steer_change": -0.5}
    assert step_reward(TASK_WEIGHTS, **moving).comfort == 0.0  # Table 1 has no such term
    weighted = replace(TASK_WEIGHTS, k_dsteer=-5.0)
    assert step_reward(weighted, **moving).comfort == pytest.approx(-5.0 * 0.25)


def test_outcome_failed():
    assert not Outcome.RUNNING.failed and not Outcome.SUCCESS.failed
    assert all(o.failed for o in (Outcome.COLLISION, Outcome.OFF_ROAD, Outcome.TIMEOUT))


def test_circle_radius_and_clearance():
    assert circle_radius(4.0, 2.0) == pytest.approx(math.sqrt(2.0))
    d_v, d_safe = nearest_clearance([(10.0, 0.0, 12.0, 2.5), (3.0, 4.0, 4.0, 2.0)], 4.0, 2.0)
    assert d_v == pytest.approx(5.0)
    assert d_safe == pytest.approx(2 * math.sqrt(2.0))
    d_v, d_safe = nearest_clearance([], 4.0, 2.0)
    assert d_v == math.inf and d_safe == pytest.approx(2 * math.sqrt(2.0))


def test_a_mapping_replaces_some_of_the_readings_weights():
    task = resolve_weights("task", {"k_c1": -150})
    assert task == replace(TASK_WEIGHTS, k_c1=-150.0)
    assert resolve_weights("paper", None) == RewardWeights()
    given = RewardWeights(k_s=-1.0)
    assert resolve_weights("task", given) is given
    with pytest.raises(ValueError, match=r"unknown \['kc1'\]"):
        resolve_weights("task", {"kc1": -150})


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        ({"k_c1": "a lot"}, r"reward_weights\.k_c1 must be a finite number"),
        ({"failure": float("nan")}, r"reward_weights\.failure must be a finite number"),
        ({"k_s": True}, r"reward_weights\.k_s must be a finite number"),
        ([-150], "must map weight names to numbers"),
    ],
)
def test_bad_reward_weights_name_the_field(weights, message):
    with pytest.raises(ValueError, match=message):
        resolve_weights("task", weights)
