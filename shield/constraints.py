"""The barrier constraints g(a) = h(f(s, a)) - (1 - lambda) h(s) <= 0 of one scene.

Row order of every constraint vector: the ego-to-vehicle constraints first, one block of 36 N
per look-ahead time (the paper's, at the next step, first), ego circle i major within a block
(row k * 36 N + i * 6 N + j), then the 12 ego-to-road constraints (row 36 N K + 2 i + e, e = 0
for the left edge, 1 for the right edge): 6 (6 N K + 2) rows in all, K = 1 + len(lookahead).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from pabal.shield.dynamics import BicycleParams, bicycle_jacobian, bicycle_step, bicycle_step_batch
from pabal.shield.geometry import (
    CIRCLE_FRACTIONS,
    N_CIRCLES,
    CircleCover,
    RoadEdges,
    circle_centres,
    signed_distance,
)
from pabal.shield.world import (
    OTHER_LENGTH,
    OTHER_PHI,
    OTHER_V,
    OTHER_WIDTH,
    OTHER_X,
    OTHER_Y,
    World,
)


@dataclass(frozen=True)
class BarrierModel:
    """Everything about one scene that does not depend on the action; points are x + iy.

    At look-ahead time tau after the next step the ego is taken to go on from f(s, a) at
    constant speed and heading, and the others at constant velocity: its circles are then at
    c(f(s, a)) + (offset_i + tau v') e^{i phi'}. tau = 0 is the paper's one-step prediction.
    """

    state: np.ndarray  # (4,) ego state s
    params: BicycleParams
    length: float  # ego length L
    offsets: np.ndarray  # (6,) ego circle offsets along its axis
    taus: np.ndarray  # (K,) look-ahead times (s) after the next step, 0 first
    radius: float  # ego circle radius r_i (L/6 in the paper, see `CircleCover`)
    others: np.ndarray  # (K, 6N) surrounding circle centres at t + 1 + tau_k (constant velocity)
    pair_radius: np.ndarray  # (6N,) r_i + r_j for each surrounding circle j
    edges: RoadEdges  # cut to the segments the ego can reach within one step
    bound: np.ndarray  # (6(6NK + 2),) (1 - lambda) h(s), the right-hand side of Eq. (16)
    reachable: np.ndarray  # rows of the ego-to-vehicle constraints that can be violated

    @classmethod
    def build(
        cls,
        world: World,
        road: RoadEdges,
        lam: float,
        cover: CircleCover,
        accel_max: float,
        lookahead: tuple[float, ...] = (),
    ) -> BarrierModel:
        """Predict the others and evaluate h(s) for the barrier's bound.

        `road` holds `world`'s edges. Every ego circle centre, now and after one step with
        a_x <= accel_max, lies within `reach` of the ego's centre now, and at look-ahead tau
        within reach + tau (|v| + max(accel_max, 0) dt), which bounds the road segments and
        vehicle pairs that can matter.
        """
        state, others, dt = world.ego_state, world.others, world.params.dt
        taus = np.array([0.0, *lookahead])
        centre = complex(state[0], state[1])
        reach = world.ego_length / 3.0 + (abs(state[3]) + 0.5 * max(accel_max, 0.0) * dt) * dt
        reach_k = reach + taus * (abs(state[3]) + max(accel_max, 0.0) * dt)
        radius = float(cover.radius(world.ego_length, world.ego_width))
        # Constant speed and heading for the surrounding vehicles (the paper's prediction f),
        # at each look-ahead time from now (for h(s)) and from the next step (for h(f(s, a))).
        now = others[:, OTHER_X] + 1j * others[:, OTHER_Y]
        phi = others[:, OTHER_PHI]
        velocity = others[:, OTHER_V] * np.exp(1j * phi)
        times = np.concatenate([taus, dt + taus])[:, None]
        circles = circle_centres(now + times * velocity, phi, others[:, OTHER_LENGTH])
        circles = circles.reshape(2, len(taus), -1)
        other_radius = cover.radius(others[:, OTHER_LENGTH], others[:, OTHER_WIDTH])
        pair_radius = radius + np.repeat(other_radius, N_CIRCLES)
        edges = road.near(centre, reach)
        offsets = world.ego_length * CIRCLE_FRACTIONS
        ego = centre + (offsets + taus[:, None] * state[3]) * np.exp(1j * state[2])  # (K, 6)
        bound = (1.0 - lam) * _h(ego, circles[0], pair_radius, radius, edges)
        # |c_i(a) - c_j| >= |centre - c_j| - reach_k, so a pair can only be violated (Eq. (14)
        # above its bound) if |centre - c_j| - reach_k < r_i + r_j - bound_ij.
        gap = np.abs(circles[1] - centre) - reach_k[:, None]  # (K, 6N)
        n_veh = len(taus) * N_CIRCLES * len(pair_radius)
        threshold = pair_radius - bound[:n_veh].reshape(len(taus), N_CIRCLES, -1)
        return cls(
            state=state,
            params=world.params,
            length=world.ego_length,
            offsets=offsets,
            taus=taus,
            radius=radius,
            others=circles[1],
            pair_radius=pair_radius,
            edges=edges,
            bound=bound,
            reachable=np.flatnonzero(gap[:, None, :] < threshold),
        )

    def max_violation_batch(self, actions: np.ndarray) -> np.ndarray:
        """max_c g_c(a) for many actions (G, 2) at once, shape (G,).

        Only the rows that can be violated are evaluated: the others are <= 0 for any action
        in the box, so the maximum is exact whenever it is positive, and its sign always is.
        """
        states = bicycle_step_batch(self.state, actions, self.params)
        model = (self.offsets, self.taus, self.others, self.pair_radius, self.radius, self.bound)
        return _max_violation(states, self.reachable, *model, *self.edges.kernel_args())

    def linearise(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """g(a) for every constraint and its Jacobian dg/da (rows, 2) at one action."""
        nxt = bicycle_step(self.state, action, self.params)
        jac = bicycle_jacobian(self.state, action, self.params)
        model = (self.offsets, self.taus, self.others, self.pair_radius, self.radius, self.bound)
        return _linearise(nxt, jac, *model, *self.edges.kernel_args())


@numba.njit(cache=True)
def _linearise(nxt, jac, offsets, taus, others, pair_radius, radius, bound, *edges):
    """`BarrierModel.linearise` after the step: rows in the module's order.

    Ego circle i at look-ahead tau_k is c = (x' + iy') + arm e^{i phi'}, arm = offset_i + tau_k v',
    so d c / d a = d(x' + iy') / d a + arm i e^{i phi'} d phi' / d a + tau_k e^{i phi'} d v' / d a;
    for Eq. (14) d h / d c = -(c - c_j) / |c - c_j|, for Eq. (15) -d sd / d c (next step only),
    and d h / d a = Re(conj(d h / d c) d c / d a).
    """
    n_taus, n_others = len(taus), others.shape[1]
    n_veh = n_taus * len(offsets) * n_others
    g, out = np.empty(n_veh + 2 * len(offsets)), np.empty((n_veh + 2 * len(offsets), 2))
    heading = np.exp(1j * nxt[2])
    ego_now, dego_now = (
        np.empty(len(offsets), np.complex128),
        np.empty((len(offsets), 2), np.complex128),
    )
    d = np.empty(2, np.complex128)
    for k in range(n_taus):
        for i in range(len(offsets)):
            arm = offsets[i] + taus[k] * nxt[3]
            ego = complex(nxt[0], nxt[1]) + arm * heading
            for m in range(2):
                d[m] = complex(jac[0, m], jac[1, m]) + arm * (1j * heading) * jac[2, m]
                d[m] += taus[k] * heading * jac[3, m]
            if k == 0:
                ego_now[i], dego_now[i] = ego, d
            for j in range(n_others):
                row = (k * len(offsets) + i) * n_others + j
                diff = ego - others[k, j]
                dist = np.sqrt(diff.real * diff.real + diff.imag * diff.imag)
                dh = diff / -max(dist, 1e-12)
                g[row] = pair_radius[j] - dist - bound[row]
                for m in range(2):
                    out[row, m] = dh.real * d[m].real + dh.imag * d[m].imag
    sd, grad = signed_distance(ego_now, *edges)
    for i in range(len(offsets)):
        for e in range(2):
            row = n_veh + 2 * i + e
            g[row] = radius - sd[i, e] - bound[row]
            for m in range(2):
                out[row, m] = -(
                    grad[i, e].real * dego_now[i, m].real + grad[i, e].imag * dego_now[i, m].imag
                )
    return g, out


@numba.njit(cache=True)
def _max_violation(states, rows, offsets, taus, others, pair_radius, radius, bound, *edges):
    """`BarrierModel.max_violation_batch` after the steps: per next state, the largest of the
    vehicle rows `rows` and the road rows."""
    n_others = others.shape[1]
    n_veh = len(taus) * len(offsets) * n_others
    worst = np.full(len(states), -np.inf)
    ego_now = np.empty(len(offsets), np.complex128)
    per_circle = max(n_others, 1)
    block, rest = np.divmod(rows, len(offsets) * per_circle)
    circle, other = np.divmod(rest, per_circle)
    for a in range(len(states)):
        centre, heading = complex(states[a, 0], states[a, 1]), np.exp(1j * states[a, 2])
        for r in range(len(rows)):
            k, i, j, row = block[r], circle[r], other[r], rows[r]
            diff = centre + (offsets[i] + taus[k] * states[a, 3]) * heading - others[k, j]
            dist = np.sqrt(diff.real * diff.real + diff.imag * diff.imag)
            worst[a] = max(worst[a], pair_radius[j] - dist - bound[row])
        for i in range(len(offsets)):
            ego_now[i] = centre + (offsets[i] + taus[0] * states[a, 3]) * heading
        sd = signed_distance(ego_now, *edges)[0]
        for i in range(len(offsets)):
            for e in range(2):
                worst[a] = max(worst[a], radius - sd[i, e] - bound[n_veh + 2 * i + e])
    return worst


def _h(
    ego: np.ndarray, others: np.ndarray, pair_radius: np.ndarray, radius: float, edges: RoadEdges
) -> np.ndarray:
    """h of Eq. (14) and Eq. (15) (with the signed distance) for ego circle centres (K, 6) and
    the others' centres (K, 6N) at each look-ahead time, in row order, shape (6(6NK + 2),).
    The road rows use the first look-ahead time (now) only."""
    h_veh = pair_radius - np.abs(ego[:, :, None] - others[:, None, :])
    h_road = radius - edges.signed_distance(ego[0])[0]
    return np.concatenate([h_veh.ravel(), h_road.ravel()])
