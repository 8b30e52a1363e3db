"""Building blocks: the bicycle Jacobian, signed distances, the QP pruning, input checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from shield_reference import barrier, random_scene, signed_distance

from pabal.shield import BicycleParams, SafetyShield, Status, World, bicycle_step
from pabal.shield.constraints import BarrierModel
from pabal.shield.core import _reachable
from pabal.shield.dynamics import bicycle_jacobian, bicycle_step_batch
from pabal.shield.geometry import CIRCLE_FRACTIONS, CircleCover, RoadEdges
from pabal.shield.qp import QpSolver

PARAMS = BicycleParams()


@settings(max_examples=60, deadline=None)
@given(
    state=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-3, 3), st.floats(0.0, 35.0)),
    action=st.tuples(st.floats(-3, 3), st.floats(-0.7, 0.7)),
)
def test_jacobian_matches_central_differences(state, action):
    state, action = np.array(state), np.array(action)
    if abs(state[3] + action[0] * PARAMS.dt) < 1e-3:  # the speed clamp's kink
        return
    eps = 1e-6
    numeric = np.stack(
        [
            (bicycle_step(state, action + e, PARAMS) - bicycle_step(state, action - e, PARAMS))
            / (2 * eps)
            for e in np.eye(2) * eps
        ],
        axis=1,
    )
    np.testing.assert_allclose(bicycle_jacobian(state, action, PARAMS), numeric, atol=1e-6)


def test_batch_step_matches_the_scalar_step():
    rng = np.random.default_rng(0)
    state = np.array([3.0, -2.0, 0.4, 0.2])
    actions = rng.uniform([-3, -0.7], [3, 0.7], size=(50, 2))
    batch = bicycle_step_batch(state, actions, PARAMS)
    for a, row in zip(actions, batch, strict=True):
        np.testing.assert_allclose(row, bicycle_step(state, a, PARAMS), rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), curved=st.booleans())
def test_signed_distance_matches_the_reference_near_and_far(seed, curved):
    world = random_scene(seed, 0, curved)
    road = RoadEdges.build(world.left_edge, world.right_edge)
    rng = np.random.default_rng(seed)
    points = world.ego_state[:2] + rng.normal(0.0, 8.0, size=(40, 2))
    ours = road.signed_distance(points @ np.array([1.0, 1j]))[0]
    for p, (left, right) in zip(points, ours, strict=True):
        assert left == pytest.approx(signed_distance(*p, world.left_edge, False), abs=1e-9)
        assert right == pytest.approx(signed_distance(*p, world.right_edge, True), abs=1e-9)


def test_signed_distance_at_a_corner_and_beyond_the_ends():
    # Left edge turning right by 90 degrees at the origin: the road is the inner quadrant.
    left = np.array([[-10.0, 0.0], [0.0, 0.0], [0.0, -10.0]])
    right = np.array([[-10.0, -20.0], [10.0, -20.0]])
    road = RoadEdges.build(left, right)
    points = np.array([1 + 1j, -1 - 1j, -30 - 1j, 5 - 30j, 20 - 19j])
    sd = road.signed_distance(points)[0]
    np.testing.assert_allclose(sd[:, 0], [-np.sqrt(2), 1.0, 1.0, -5.0, -20.0])
    # Beyond its ends the right edge continues as a line: y = -20 everywhere.
    np.testing.assert_allclose(sd[:, 1], [21.0, 19.0, 19.0, -10.0, 1.0])


def test_straight_edges_collapse_to_lines_with_the_same_distances():
    xs = np.array([-50.0, -20.0, -20.0, 0.0, 35.0, 60.0])  # with a repeated point
    left = np.stack([xs, np.full_like(xs, 4.0)], axis=1)
    right = np.stack([xs, np.full_like(xs, -4.0)], axis=1)
    road = RoadEdges.build(left, right)
    assert len(road.start) == 2
    near = road.near(0.0 + 0.0j, 5.0)
    assert near.lines
    points = np.array([0.5 + 1j, -3 - 3.5j, 2 + 4.5j])
    np.testing.assert_allclose(near.signed_distance(points)[0], road.signed_distance(points)[0])
    np.testing.assert_allclose(near.signed_distance(points)[0][:, 0], [3.0, 7.5, -0.5])


def test_an_edge_needs_two_distinct_points():
    world = random_scene(0, 1, False)
    bad = dataclasses.replace(world, left_edge=np.array([[1.0, 2.0], [1.0, 2.0]]))
    with pytest.raises(ValueError, match="two distinct points"):
        SafetyShield().correct(bad, np.zeros(2))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), u=st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
@example(seed=537, u=(0.0, 0.0))  # infeasible: the slack's penalty dominates the objective
def test_pruned_rows_cannot_bind_in_the_qp(seed, u):
    """The QP over the kept rows has the same solution as the QP over every row: its minimiser
    meets every row, pruned ones included, at the same objective."""
    world = random_scene(seed, 6, False)
    half = np.array([3.0, 0.7])
    u = np.array(u)
    road = RoadEdges.build(world.left_edge, world.right_edge)
    model = BarrierModel.build(world, road, 0.5, CircleCover(), 3.0)
    g, jac = model.linearise(u * half)
    jac_u = jac * half
    low, high = np.maximum(u - 0.5, -1), np.minimum(u + 0.5, 1)
    keep = _reachable(g, jac_u, u, low, high)
    u_star, weight, penalty, tightening = np.array([0.3, -0.2]), np.array([0.2, 1.0]), 1e4, 1e-5
    pruned = QpSolver(penalty, tightening).solve(u_star, weight, u, g[keep], jac_u[keep], low, high)
    full = QpSolver(penalty, tightening).solve(u_star, weight, u, g, jac_u, low, high)

    def objective(x, t):
        return np.sum(weight * (x - u_star) ** 2) + penalty * t

    # A binding dropped row would be violated by the pruned minimiser.
    violation = jac_u @ pruned[0] - (jac_u @ u - g - tightening) - pruned[1]
    assert violation.max() <= 1e-6
    # Clarabel's stated accuracy is relative (tol_gap_rel = 1e-8 of the objective): with a
    # slack the objective is dominated by penalty * t, and the minimiser is only as accurate
    # as that; without one, it is pinned to 1e-4.
    assert objective(*pruned) == pytest.approx(objective(*full), rel=1e-7, abs=1e-7)
    assert pruned[1] == pytest.approx(full[1], abs=1e-6)
    if full[1] < 1e-6:
        np.testing.assert_allclose(pruned[0], full[0], atol=1e-4)


def _linearised(seed: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    world = random_scene(seed, 6, False)
    road = RoadEdges.build(world.left_edge, world.right_edge)
    g, jac = BarrierModel.build(world, road, 0.5, CircleCover(), 3.0).linearise(u * [3.0, 0.7])
    return g, jac * [3.0, 0.7]


def test_a_qp_answer_does_not_depend_on_the_problem_before():
    """The same QP gets bit for bit the same answer from a fresh solver and from one that has
    solved another problem of its size first (Clarabel keeps the scaling it was set up with)."""
    u, low, high = np.zeros(2), -np.ones(2), np.ones(2)
    u_star, weight = np.array([0.3, -0.2]), np.array([0.2, 1.0])
    first, second = _linearised(1, u), _linearised(2, u)
    assert len(first[0]) == len(second[0])
    used = QpSolver(1e4, 1e-5)
    used.solve(u_star, weight, u, *first, low, high)
    after = used.solve(u_star, weight, u, *second, low, high)
    alone = QpSolver(1e4, 1e-5).solve(u_star, weight, u, *second, low, high)
    np.testing.assert_array_equal(after[0], alone[0])
    assert after[1] == alone[1]


def test_corrections_do_not_depend_on_the_order_of_the_scenes():
    """One shield correcting scenes forward and another in reverse give identical answers."""
    scenes = [(random_scene(seed, 8, seed % 2 == 1), np.array([2.0, 0.3])) for seed in range(24)]
    shield, reverse_shield = SafetyShield(), SafetyShield()
    forward = [shield.correct(*scene) for scene in scenes]
    reverse = [reverse_shield.correct(*scene) for scene in scenes[::-1]][::-1]
    assert sum(r.status is not Status.UNCHANGED for r in forward) >= 5
    for a, b in zip(forward, reverse, strict=True):
        assert a.status is b.status
        np.testing.assert_array_equal(a.action, b.action)


def test_out_of_bounds_action_is_brought_into_the_box():
    left = np.array([[-100.0, 5.0], [100.0, 5.0]])
    right = np.array([[-100.0, -5.0], [100.0, -5.0]])
    world = World(np.array([0.0, 0.0, 0.0, 10.0]), 4.5, 1.8, np.zeros((0, 6)), left, right)
    result = SafetyShield().correct(world, np.array([5.0, 0.0]))
    assert result.status is Status.CORRECTED
    np.testing.assert_allclose(result.action, [3.0, 0.0], atol=1e-6)


def test_float32_action_that_is_safe_comes_back_exactly():
    world = random_scene(3, 0, False)
    action = np.array([0.1, 0.0], dtype=np.float32)
    if barrier(world, action.astype(float), 0.5).max() <= 0:
        result = SafetyShield().correct(world, action)
        assert result.status is Status.UNCHANGED
        assert np.array_equal(result.action.astype(np.float32), action)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"ego_state": np.zeros(3)}, "ego_state"),
        ({"others": np.zeros((2, 5))}, "others"),
        ({"left_edge": np.zeros((1, 2))}, "left_edge"),
        ({"ego_width": -1.0}, "ego_width"),
        ({"params": BicycleParams(dt=0.0)}, "params"),
    ],
)
def test_ill_shaped_world_is_a_value_error(change, message):
    world = dataclasses.replace(random_scene(1, 2, False), **change)
    with pytest.raises(ValueError, match=message):
        SafetyShield().correct(world, np.zeros(2))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"lam": 0.0},
        {"lam": 1.5},
        {"margin": -0.1},
        {"action_low": np.array([1.0, 1.0])},
        {"lookahead": (0.3, 0.0)},
        {"lookahead": (float("nan"),)},
    ],
)
def test_bad_settings_are_a_value_error(kwargs):
    with pytest.raises(ValueError):
        SafetyShield(**kwargs)


def test_wrong_action_shape_is_a_value_error():
    with pytest.raises(ValueError, match="shape"):
        SafetyShield().correct(random_scene(0, 0, False), np.zeros(3))


def test_metrics_count_calls_interventions_and_latency():
    shield = SafetyShield(0.5)
    rng = np.random.default_rng(4)
    statuses = []
    for seed in range(30):
        world = random_scene(seed, 4, False)
        statuses.append(shield.correct(world, rng.uniform([-3, -0.7], [3, 0.7])).status)
    m = shield.metrics()
    assert m["shield/calls"] == 30
    assert m["shield/interventions"] == sum(s is not Status.UNCHANGED for s in statuses)
    assert m["shield/infeasible"] == sum(s is Status.INFEASIBLE for s in statuses)
    assert 0 < m["shield/solve_ms_p50"] <= m["shield/solve_ms_p99"] <= m["shield/solve_ms_max"]
    shield.reset_metrics()
    assert shield.metrics()["shield/calls"] == 0


def test_margin_inflates_every_circle():
    world = random_scene(5, 3, False)
    road = RoadEdges.build(world.left_edge, world.right_edge)
    plain = BarrierModel.build(world, road, 1.0, CircleCover(), 3.0).linearise(np.zeros(2))[0]
    cover = CircleCover(margin=0.25)
    inflated = BarrierModel.build(world, road, 1.0, cover, 3.0).linearise(np.zeros(2))[0]
    n_veh = 36 * len(world.others)
    np.testing.assert_allclose(inflated[:n_veh] - plain[:n_veh], 0.5)
    np.testing.assert_allclose(inflated[n_veh:] - plain[n_veh:], 0.25)


@settings(max_examples=30, deadline=None)
@given(length=st.floats(2.0, 15.0), width=st.floats(1.0, 3.0), seed=st.integers(0, 2**32 - 1))
def test_footprint_circles_cover_the_rectangle_and_paper_ones_need_not(length, width, seed):
    centres = CIRCLE_FRACTIONS * length
    rng = np.random.default_rng(seed)
    points = rng.uniform([-length / 2, -width / 2], [length / 2, width / 2], size=(200, 2))
    points = np.vstack([points, [[length / 2, width / 2]]])  # a corner

    def covered(radius: float) -> np.ndarray:
        d = np.hypot(points[:, None, 0] - centres, points[:, None, 1])
        return (d <= radius + 1e-9).any(axis=1)

    assert covered(float(CircleCover(footprint=True).radius(length, width))).all()
    assert not covered(float(CircleCover().radius(length, width)))[-1]  # L/6 misses the corner


def test_footprint_shield_keeps_the_rectangle_on_the_road():
    """Drifting toward the edge: with footprint circles the corner stays inside the road."""
    left = np.array([[-100.0, 5.0], [100.0, 5.0]])
    right = np.array([[-100.0, -5.0], [100.0, -5.0]])
    world = World(np.array([0.0, -3.6, -0.1, 15.0]), 5.0, 2.0, np.zeros((0, 6)), left, right)
    shield = SafetyShield(0.5, footprint=True)
    for _ in range(30):
        result = shield.correct(world, np.array([0.0, -0.1]))
        state = bicycle_step(world.ego_state, result.action, world.params)
        world = dataclasses.replace(world, ego_state=state)
        c, s = np.cos(state[2]), np.sin(state[2])
        corners_y = state[1] + np.array([2.5 * s + c, 2.5 * s - c, -2.5 * s + c, -2.5 * s - c])
        assert corners_y.min() >= -5.0 and corners_y.max() <= 5.0


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_others=st.integers(1, 6),
    curved=st.booleans(),
    u=st.tuples(st.floats(-0.95, 0.95), st.floats(-0.95, 0.95)),
)
def test_lookahead_rows_and_jacobian_match_the_reference(seed, n_others, curved, u):
    world = random_scene(seed, n_others, curved)
    action = np.array(u) * np.array([3.0, 0.7])
    if abs(world.ego_state[3] + action[0] * PARAMS.dt) < 1e-3:  # the speed clamp's kink
        return
    road = RoadEdges.build(world.left_edge, world.right_edge)
    model = BarrierModel.build(world, road, 0.5, CircleCover(), 3.0, (0.3, 1.0))
    g, jac = model.linearise(action)
    np.testing.assert_allclose(g, barrier(world, action, 0.5, (0.3, 1.0)), atol=1e-9)
    eps = 1e-6
    numeric = np.stack(
        [
            (model.linearise(action + e)[0] - model.linearise(action - e)[0]) / (2 * eps)
            for e in np.eye(2) * eps
        ],
        axis=1,
    )
    # Rows at a kink of the signed distance (nearest point jumping segment) are not smooth.
    smooth = np.abs(jac - numeric).max(axis=1) < 1e-4
    assert smooth.mean() > 0.95
    # Every row the batch scan evaluates agrees with the full linearisation where it matters.
    batch = model.max_violation_batch(action[None])[0]
    assert batch <= g.max() + 1e-9 and (batch > 0) == (g.max() > 0)


@pytest.mark.parametrize("curved", [False, True])
def test_the_grid_scan_without_other_vehicles_is_the_road_rows_maximum(curved):
    world = random_scene(3, 0, curved)
    model = BarrierModel.build(
        world, RoadEdges.build(world.left_edge, world.right_edge), 0.5, CircleCover(), 3.0
    )
    actions = np.stack(np.meshgrid(np.linspace(-3, 3, 5), np.linspace(-0.7, 0.7, 7)), -1)
    actions = actions.reshape(-1, 2)
    batch = model.max_violation_batch(actions)
    np.testing.assert_allclose(batch, [model.linearise(a)[0].max() for a in actions], atol=1e-12)


def test_lookahead_sees_a_faster_car_closing_from_behind():
    """A car 12 m behind in the lane the ego is entering, 10 m/s faster: the one-step barrier
    lets the ego go on into the lane, a 1 s look-ahead does not."""
    left = np.array([[-200.0, 3.75], [200.0, 3.75]])
    right = np.array([[-200.0, -3.75], [200.0, -3.75]])
    ego = np.array([0.0, -1.2, 0.08, 14.0])
    others = np.array([[-12.0, 1.875, 0.0, 24.0, 5.0, 1.8]])
    world = World(ego, 5.0, 1.8, others, left, right)
    keep_going = np.array([0.0, 0.0])
    assert SafetyShield(0.5).correct(world, keep_going).status is Status.UNCHANGED
    result = SafetyShield(0.5, lookahead=(1.0,)).correct(world, keep_going)
    assert result.status is Status.CORRECTED
    assert result.action[1] < 0.0 or result.action[0] > 0.0  # steers away or speeds up
    assert barrier(world, result.action, 0.5, (1.0,)).max() <= 1e-6


def test_an_action_out_of_reach_is_the_nearest_reachable_one_and_no_correction():
    """The actuator limit clips it anyway: the shield does not count that as intervening."""
    left = np.array([[-100.0, 5.0], [100.0, 5.0]])
    right = np.array([[-100.0, -5.0], [100.0, -5.0]])
    reach = (np.array([-3.0, 0.1]), np.array([3.0, 0.14]))
    world = World(
        np.array([0.0, 0.0, 0.0, 5.0]), 4.5, 1.8, np.zeros((0, 6)), left, right, reachable=reach
    )
    result = SafetyShield().correct(world, np.array([0.5, 0.0]))
    assert result.status is Status.UNCHANGED
    np.testing.assert_allclose(result.action, [0.5, 0.1], atol=1e-12)


@pytest.mark.parametrize(
    ("reachable", "message"),
    [
        ((np.zeros(3), np.ones(3)), "shape"),
        ((np.array([0.0, np.nan]), np.ones(2)), "finite"),
        ((np.ones(2), np.zeros(2)), "exceeds"),
        ("no", "low, high"),
    ],
)
def test_a_bad_reachable_box_is_a_value_error(reachable, message):
    world = dataclasses.replace(random_scene(1, 2, False), reachable=reachable)
    with pytest.raises(ValueError, match=f"world.reachable.*{message}|{message}"):
        SafetyShield().correct(world, np.zeros(2))


COMPILES_NOTHING = """
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from shield_reference import random_scene
from pabal.shield import SafetyShield, constraints, geometry

modules = (constraints, geometry)
kernels = {n: f for m in modules for n, f in vars(m).items() if hasattr(f, "signatures")}
counts = lambda: {n: len(f.signatures) for n, f in kernels.items()}
before = counts()
shields = [SafetyShield(0.5, footprint=True), SafetyShield(0.1, lookahead=(0.3,))]
built = counts()
statuses = [
    s.correct(random_scene(seed, seed % 9, seed % 2 == 1), np.array([3.0, 0.6])).status.value
    for seed in range(40) for s in shields
]
print(json.dumps({"before": before, "built": built, "after": counts(), "statuses": statuses}))
"""


def test_numba_compiles_when_a_shield_is_built_not_in_a_correction():
    """A correction's `solve_ms` (and so `solve_ms_p99`) holds no compilation: in a new
    process, building the first shield compiles (or loads from numba's cache) every loop,
    and corrections on straight and curved roads, feasible or not, with and without
    look-ahead, compile nothing more."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    here = str(Path(__file__).parent)
    out = subprocess.run(
        [sys.executable, "-c", COMPILES_NOTHING, here], capture_output=True, text=True, check=True
    )
    found = json.loads(out.stdout)
    assert not any(found["before"].values()), found  # nothing compiled at import
    called_from_python = ("_linearise", "_max_violation", "signed_distance", "_near")
    assert all(found["built"][name] == 1 for name in called_from_python), found
    assert found["after"] == found["built"]
    assert {"corrected", "infeasible"} <= set(found["statuses"])
