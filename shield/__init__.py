"""Barrier-function safety shield: maps a driving policy's action to the nearest safe action.

This is the online correction of Kong et al., "Decision-Making under On-Ramp merge Scenarios by
Distributional Soft Actor-Critic Algorithm", section "Online action correction with state
constraints" and Algorithm 1 (part 2). Equation numbers below follow the order of the paper's
equations: (13) the correction QP, (14) ego-to-vehicle constraint, (15) ego-to-road constraint,
(16) barrier condition, (17) its geometric bound. It depends on numpy, numba and clarabel only.

Units and frames
    World x/y frame in m (SUMO's network frame), headings counter-clockwise from +x in rad,
    speeds in m/s, time step `World.params.dt` in s. Action a = [a_x, delta]: longitudinal
    acceleration in m/s^2 and front wheel angle in rad (positive steers left), bounded by
    `ACTION_LOW`/`ACTION_HIGH` = [-3, -0.7] / [3, 0.7] unless the shield is given others, and
    each call further by `World.reachable` when an actuator limit narrows what the ego can do.

Geometry (Eqs. (14), (15))
    Every vehicle of length L is six circles of radius r = L/6 on its axis, centres at offsets
    -L/3, -L/5, ..., +L/3 from its centre (the end circles touch its front and rear); with
    `footprint=True` the radius is sqrt((L/6)^2 + (W/2)^2) instead, so that the circles cover
    the vehicle's L x W rectangle, and `margin` adds to either. With ego circle centres c_i
    and surrounding circle centres c_j (N vehicles, 6N circles):

        h_ij = r_i + r_j - |c_i - c_j|              36 N ego-to-vehicle constraints
        h_ik = r_i - sd_k(c_i)                      12 ego-to-road constraints, k = left, right

    sd_k is the signed distance to road edge k, positive on the road side: the paper's distance
    to the nearest edge point, signed so that a circle beyond the edge is violating rather than
    "far away". The end segments of each edge polyline extend to infinite rays. h <= 0 is safe;
    6 (6N + 2) constraints in all.

Prediction f(s, a)
    The ego moves by one step of the kinematic bicycle model `bicycle_step` (the env's own
    function); the others keep their speed and heading for one step.

Barrier condition (Eq. (16)) and correction (Eq. (13))
    g(a) = h(f(s, a)) - (1 - lambda) h(s) <= 0 for every constraint, lambda in (0, 1]; by
    Eq. (17) h then decays at least as fast as (1 - lambda)^t. If a* meets all of them and the
    bounds, it is returned unchanged (bit for bit). Otherwise the shield solves

        min_a |W (a - a*)|^2   s.t.  g(a) <= 0,  ACTION_LOW <= a <= ACTION_HIGH,

    with W = diag(1, w_delta) in m/s^2 per unit: a wheel-angle change weighs as the lateral
    acceleration it causes at the ego's speed v, w_delta = v^2 / (lf + lr) (from
    a_y = v^2 tan(delta) / (lf + lr)), against m/s^2 of a_x, and never less than the ratio of
    the action half-ranges (3 / 0.7), so that at a standstill the metric is that of the
    normalised action box. At speed, small swerves are therefore dear and braking is cheap.
    Sequential QP: linearise g at the iterate with the analytic Jacobian of `bicycle_step`,
    solve the QP with Clarabel inside a trust region, repeat; every iterate is checked
    against all true nonlinear constraints, and only an iterate that meets them all can be
    returned as `corrected`. Rows whose linearisation stays below its bound everywhere in the
    QP's box are left out of the QP; that cannot change its solution. The safe set is not convex,
    so when the SQP from a* finds no safe action a second one starts from the nearest safe
    point of a scan over a grid of actions. No safe action at all: status `infeasible`, and
    the action that minimises the worst violation max_c g_c (one slack shared by all rows,
    with a heavy linear penalty).

Limits of the one-step barrier
    f predicts one step (0.1 s), in which a_x moves the ego by only a_x dt^2 / 2 = 5 mm per
    m/s^2. Braking suffices only for small violations; otherwise the shield has to steer,
    and closing at speed on a stopped car with no room to swerve it reports `infeasible` and
    brakes fully. That is the paper's formulation; lambda and the policy's safety-aware
    training carry the longitudinal part.

Public API: `SafetyShield`, `ShieldResult`, `Status`, `World`, `BicycleParams`, `bicycle_step`,
`barrier_values`. The gymnasium wrapper lives in `pabal.shield.gym_wrapper`.
"""

from __future__ import annotations

import numpy as np

from pabal.shield.constraints import BarrierModel
from pabal.shield.core import SafetyShield, ShieldResult, Status, check_action, check_world
from pabal.shield.dynamics import ACTION_HIGH, ACTION_LOW, BicycleParams, bicycle_step
from pabal.shield.geometry import CircleCover, RoadEdges
from pabal.shield.world import World


def barrier_values(
    world: World,
    action: np.ndarray,
    lam: float,
    *,
    footprint: bool = False,
    margin: float = 0.0,
    lookahead: tuple[float, ...] = (),
) -> np.ndarray:
    """g(a) of Eq. (16) for every constraint (6 (6NK + 2),): <= 0 means the action is safe.

    `footprint`, `margin` and `lookahead` are as in `SafetyShield`."""
    a = check_action(action)
    check_world(world)
    road = RoadEdges.build(world.left_edge, world.right_edge)
    cover = CircleCover(footprint=footprint, margin=margin)
    model = BarrierModel.build(world, road, lam, cover, float(a[0]), tuple(lookahead))
    return model.linearise(a)[0]


__all__ = [
    "ACTION_HIGH",
    "ACTION_LOW",
    "BicycleParams",
    "SafetyShield",
    "ShieldResult",
    "Status",
    "World",
    "barrier_values",
    "bicycle_step",
]
