"""The barrier constraints g(a) = h(f(s, a)) - (1 - lambda) h(s) <= 0 of one scene.

Row order of every constraint vector: the 36 N ego-to-vehicle constraints first, ego circle i
major (row i * 6N + j), then the 12 ego-to-road constraints (row 36 N + 2 i + k, k = 0 for the
left edge, 1 for the right edge): 6 (6N + 2) rows in all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pabal.shield.dynamics import BicycleParams, bicycle_jacobian, bicycle_step, bicycle_step_batch
from pabal.shield.geometry import (
    CIRCLE_FRACTIONS,
    N_CIRCLES,
    CircleCover,
    RoadEdges,
    circle_centres,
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
    """Everything about one scene that does not depend on the action; points are x + iy."""

    state: np.ndarray  # (4,) ego state s
    params: BicycleParams
    length: float  # ego length L
    offsets: np.ndarray  # (6,) ego circle offsets along its axis
    radius: float  # ego circle radius r_i (L/6 in the paper, see `CircleCover`)
    others: np.ndarray  # (6N,) surrounding circle centres at t + 1 (constant velocity)
    pair_radius: np.ndarray  # (6N,) r_i + r_j for each surrounding circle j
    edges: RoadEdges  # cut to the segments the ego can reach within one step
    bound: np.ndarray  # (6(6N + 2),) (1 - lambda) h(s), the right-hand side of Eq. (16)
    reachable: np.ndarray  # rows of the ego-to-vehicle constraints that can be violated

    @classmethod
    def build(
        cls,
        world: World,
        road: RoadEdges,
        lam: float,
        cover: CircleCover,
        accel_max: float,
    ) -> BarrierModel:
        """Predict the others one step and evaluate h(s) for the barrier's bound.

        `road` holds `world`'s edges. Every ego circle centre, now and after one step with
        a_x <= accel_max, lies within `reach` of the ego's centre now, which bounds the road
        segments and vehicle pairs that can matter.
        """
        state, others, dt = world.ego_state, world.others, world.params.dt
        centre = complex(state[0], state[1])
        reach = world.ego_length / 3.0 + (abs(state[3]) + 0.5 * max(accel_max, 0.0) * dt) * dt
        radius = float(cover.radius(world.ego_length, world.ego_width))
        # Constant speed and heading for the surrounding vehicles (the paper's prediction f):
        # their circles now (row 0) and after one step (row 1).
        now = others[:, OTHER_X] + 1j * others[:, OTHER_Y]
        phi = others[:, OTHER_PHI]
        nxt = now + others[:, OTHER_V] * dt * np.exp(1j * phi)
        circles = circle_centres(np.stack([now, nxt]), phi, others[:, OTHER_LENGTH])
        circles = circles.reshape(2, -1)
        other_radius = cover.radius(others[:, OTHER_LENGTH], others[:, OTHER_WIDTH])
        pair_radius = radius + np.repeat(other_radius, N_CIRCLES)
        edges = road.near(centre, reach)
        offsets = world.ego_length * CIRCLE_FRACTIONS
        ego = centre + offsets * np.exp(1j * state[2])
        bound = (1.0 - lam) * _h(ego, circles[0], pair_radius, radius, edges)
        # |c_i(a) - c_j| >= |centre - c_j| - reach, so a pair can only be violated (Eq. (14)
        # above its bound) if |centre - c_j| - reach < r_i + r_j - bound_ij.
        gap = np.abs(circles[1] - centre) - reach
        threshold = pair_radius - bound[: N_CIRCLES * len(pair_radius)].reshape(N_CIRCLES, -1)
        return cls(
            state=state,
            params=world.params,
            length=world.ego_length,
            offsets=offsets,
            radius=radius,
            others=circles[1],
            pair_radius=pair_radius,
            edges=edges,
            bound=bound,
            reachable=np.flatnonzero(gap < threshold),
        )

    def max_violation_batch(self, actions: np.ndarray) -> np.ndarray:
        """max_c g_c(a) for many actions (G, 2) at once, shape (G,).

        Only the rows that can be violated are evaluated: the others are <= 0 for any action
        in the box, so the maximum is exact whenever it is positive, and its sign always is.
        """
        states = bicycle_step_batch(self.state, actions, self.params)
        ego = circle_centres(states[:, 0] + 1j * states[:, 1], states[:, 2], self.length)
        i, j = np.divmod(self.reachable, max(len(self.pair_radius), 1))
        g_veh = self.pair_radius[j] - np.abs(ego[:, i] - self.others[j])  # (G, P)
        g_veh -= self.bound[self.reachable]
        sd = self.edges.signed_distance(ego.ravel())[0].reshape(len(actions), -1)
        g_road = self.radius - sd - self.bound[N_CIRCLES * len(self.pair_radius) :]
        return np.maximum(g_veh.max(axis=1, initial=-np.inf), g_road.max(axis=1))

    def linearise(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """g(a) for every constraint and its Jacobian dg/da (rows, 2) at one action."""
        nxt = bicycle_step(self.state, action, self.params)
        jac = bicycle_jacobian(self.state, action, self.params)
        heading = np.exp(1j * nxt[2])
        ego = complex(nxt[0], nxt[1]) + self.offsets * heading  # (6,)
        # d c_i / d a = d(x + iy) / d a + offset_i * i e^{i phi} d phi / d a, (6, 2)
        dego = (jac[0] + 1j * jac[1]) + np.outer(self.offsets * (1j * heading), jac[2])
        diff = ego[:, None] - self.others  # (6, 6N)
        dist = np.abs(diff)
        sd, grad = self.edges.signed_distance(ego)  # (6, 2)
        # d h / d c_i as x + iy, (6, 6N + 2): -(c_i - c_j) / |c_i - c_j| for Eq. (14) and
        # -d sd_k / d c_i for Eq. (15). Chain rule d h / d a = Re(conj(d h / d c) d c / d a),
        # one batched product of the real views (6, 6N + 2, xy) @ (6, xy, a).
        dh = np.concatenate([diff / -np.maximum(dist, 1e-12), -grad], axis=1)
        dc = dego.view(np.float64).reshape(N_CIRCLES, 2, 2).transpose(0, 2, 1)
        jac_rows = dh.view(np.float64).reshape(N_CIRCLES, -1, 2) @ dc
        n = len(self.others)
        g = np.concatenate([(self.pair_radius - dist).ravel(), (self.radius - sd).ravel()])
        jac_all = np.concatenate([jac_rows[:, :n].reshape(-1, 2), jac_rows[:, n:].reshape(-1, 2)])
        return g - self.bound, jac_all


def _h(
    ego: np.ndarray, others: np.ndarray, pair_radius: np.ndarray, radius: float, edges: RoadEdges
) -> np.ndarray:
    """h of Eq. (14) and Eq. (15) (with the signed distance) for ego circle centres (6,) and
    the others' centres (6N,), in row order, shape (6(6N + 2),)."""
    h_veh = pair_radius - np.abs(ego[:, None] - others)
    h_road = radius - edges.signed_distance(ego)[0]
    return np.concatenate([h_veh.ravel(), h_road.ravel()])
