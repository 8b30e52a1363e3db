"""Property tests of `SafetyShield.correct` on random scenes, against the loop reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shield_reference import HALF_RANGE, barrier, metric_dist, metric_weights, random_scene

from pabal.shield import ACTION_HIGH, ACTION_LOW, SafetyShield, Status

SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

scenes = st.builds(
    random_scene,
    seed=st.integers(0, 2**32 - 1),
    n_others=st.integers(0, 8),
    curved=st.booleans(),
)
actions = st.tuples(
    st.floats(ACTION_LOW[0], ACTION_HIGH[0]), st.floats(ACTION_LOW[1], ACTION_HIGH[1])
).map(np.array)
lams = st.sampled_from([0.1, 0.5, 1.0])
lookaheads = st.sampled_from([(), (0.3,), (0.5, 1.5)])


@SETTINGS
@given(world=scenes, action=actions, lam=lams, lookahead=lookaheads)
def test_safe_action_comes_back_bit_for_bit_and_unsafe_one_does_not(world, action, lam, lookahead):
    result = SafetyShield(lam, lookahead=lookahead).correct(world, action)
    g = barrier(world, action, lam, lookahead)
    if g.max() <= -1e-9:
        assert result.status is Status.UNCHANGED
        assert result.action.tobytes() == action.tobytes()
    elif g.max() >= 1e-9:
        assert result.status is not Status.UNCHANGED


@SETTINGS
@given(world=scenes, action=actions, lam=lams, lookahead=lookaheads)
def test_corrected_action_meets_every_true_constraint_within_bounds(world, action, lam, lookahead):
    result = SafetyShield(lam, lookahead=lookahead).correct(world, action)
    assert np.all(result.action >= ACTION_LOW) and np.all(result.action <= ACTION_HIGH)
    g = barrier(world, result.action, lam, lookahead)
    blocks = 1 + len(lookahead)
    assert len(g) == result.n_constraints == 6 * (6 * len(world.others) * blocks + 2)
    assert result.max_violation == pytest.approx(g.max(), abs=1e-9)
    if result.status is Status.CORRECTED:
        assert g.max() <= 1e-6
    if result.status is Status.INFEASIBLE:
        assert g.max() > 0.0


@SETTINGS
@given(world=scenes, action=actions, lam=lams, lookahead=lookaheads, seed=st.integers(0, 2**32 - 1))
def test_never_farther_than_a_known_feasible_action(world, action, lam, lookahead, seed):
    """Random actions that meet every constraint bound the correction's distance from a*."""
    result = SafetyShield(lam, lookahead=lookahead).correct(world, action)
    if result.status is Status.UNCHANGED:  # distance 0: nothing is nearer
        return
    rng = np.random.default_rng(seed)
    candidates = rng.uniform(ACTION_LOW, ACTION_HIGH, size=(20, 2))
    feasible = [a for a in candidates if barrier(world, a, lam, lookahead).max() <= 0.0]
    if feasible:
        assert result.status is not Status.INFEASIBLE
        nearest = min(metric_dist(world, a, action) for a in feasible)
        # 1e-3 of the larger weighted half-range: the SQP's stopping tolerance and tightening.
        slack = 1e-3 * float(np.max(metric_weights(world) * HALF_RANGE))
        assert metric_dist(world, result.action, action) <= nearest + slack


@SETTINGS
@given(world=scenes, action=actions, lam=lams, lookahead=lookaheads)
def test_pruning_does_not_change_the_answer(world, action, lam, lookahead, monkeypatch):
    """Rows dropped from the QP could not bind: every row gives the same action, up to the
    SQP's stopping tolerance (the iterates differ at the level of the QP solver's accuracy)."""
    pruned = SafetyShield(lam, lookahead=lookahead).correct(world, action)
    with monkeypatch.context() as patch:
        patch.setattr("pabal.shield.core._reachable", lambda g, *_: np.ones(len(g), dtype=bool))
        full = SafetyShield(lam, lookahead=lookahead).correct(world, action)
    assert pruned.status is full.status
    np.testing.assert_allclose(pruned.action / HALF_RANGE, full.action / HALF_RANGE, atol=2e-3)


FIELDS = ["ego_state", "others", "left_edge", "right_edge", "ego_length", "action"]


@settings(max_examples=30, deadline=None)
@given(
    world=scenes,
    field=st.sampled_from(FIELDS),
    bad=st.sampled_from([np.nan, np.inf, -np.inf]),
    index=st.integers(0, 1000),
)
def test_nan_or_inf_anywhere_is_a_clear_value_error(world, field, bad, index):
    action = np.array([0.0, 0.0])
    if field == "action":
        action[index % 2] = bad
    elif field == "ego_length":
        world = dataclasses.replace(world, ego_length=bad)
    else:
        value = np.array(getattr(world, field), dtype=float)
        if value.size == 0:
            value = np.zeros((1, 6))
        value.flat[index % value.size] = bad
        world = dataclasses.replace(world, **{field: value})
    with pytest.raises(ValueError, match=field):
        SafetyShield().correct(world, action)
