"""An independent, loop-based statement of the barrier constraints, and random scenes.

The tests check the shield against this, not against the shield's own vectorised code.
"""

from __future__ import annotations

import math

import numpy as np

from pabal.shield import ACTION_HIGH, ACTION_LOW, World, bicycle_step

HALF_RANGE = (ACTION_HIGH - ACTION_LOW) / 2


def circles(x: float, y: float, phi: float, length: float) -> list[tuple[float, float, float]]:
    """Six circles (cx, cy, r) of radius L/6, centres -L/3 ... L/3 along the heading."""
    r = length / 6
    return [
        (x + (k * 2 / 15 - 1 / 3) * length * math.cos(phi),
         y + (k * 2 / 15 - 1 / 3) * length * math.sin(phi), r)
        for k in range(6)
    ]  # fmt: skip


def signed_distance(px: float, py: float, edge: np.ndarray, road_on_left: bool) -> float:
    """Distance to the polyline (end segments as rays), positive on the road side."""
    best, sign = math.inf, 1.0
    n = len(edge) - 1
    for s in range(n):
        ax, ay = edge[s]
        dx, dy = edge[s + 1] - edge[s]
        t = ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)
        t = min(max(t, -math.inf if s == 0 else 0.0), math.inf if s == n - 1 else 1.0)
        dist = math.hypot(px - ax - t * dx, py - ay - t * dy)
        if dist < best:
            left_of_segment = dx * (py - ay) - dy * (px - ax) >= 0
            best, sign = dist, (1.0 if left_of_segment == road_on_left else -1.0)
    return sign * best


def vehicle_h(world: World, ego_pose: np.ndarray, other_poses: list[np.ndarray]) -> list[float]:
    """h of Eq. (14) in the shield's row order, for given ego and others' poses."""
    values = []
    for cx, cy, r in circles(*ego_pose[:3], world.ego_length):
        for pose, other in zip(other_poses, world.others, strict=True):
            for ox, oy, r_o in circles(*pose, other[4]):
                values.append(r + r_o - math.hypot(cx - ox, cy - oy))
    return values


def road_h(world: World, ego_pose: np.ndarray) -> list[float]:
    """h of Eq. (15) in the shield's row order."""
    values = []
    for cx, cy, r in circles(*ego_pose[:3], world.ego_length):
        values.append(r - signed_distance(cx, cy, world.left_edge, road_on_left=False))
        values.append(r - signed_distance(cx, cy, world.right_edge, road_on_left=True))
    return values


def ahead(pose: np.ndarray, speed: float, seconds: float) -> np.ndarray:
    """A pose moved on at constant speed and heading."""
    x, y, phi = pose[:3]
    return np.array([x + speed * seconds * math.cos(phi), y + speed * seconds * math.sin(phi), phi])


def barrier(
    world: World, action: np.ndarray, lam: float, lookahead: tuple[float, ...] = ()
) -> np.ndarray:
    """g(a) = h(f(s, a)) - (1 - lam) h(s) for every constraint: the vehicle rows at the next
    step and at each look-ahead time after it, then the road rows at the next step."""
    dt = world.params.dt
    nxt = bicycle_step(world.ego_state, action, world.params)
    h_now, h_next = [], []
    for tau in (0.0, *lookahead):
        others_now = [ahead(o, o[3], tau) for o in world.others]
        others_next = [ahead(o, o[3], dt + tau) for o in world.others]
        ego_now = ahead(world.ego_state, world.ego_state[3], tau)
        h_now += vehicle_h(world, ego_now, others_now)
        h_next += vehicle_h(world, ahead(nxt, nxt[3], tau), others_next)
    h_now += road_h(world, world.ego_state)
    h_next += road_h(world, nxt)
    return np.array(h_next) - (1 - lam) * np.array(h_now)


def metric_weights(world: World) -> np.ndarray:
    """The shield's documented metric: delta weighs v^2 / (lf + lr) m/s^2 per rad, at least
    the ratio of the action half-ranges."""
    wheelbase = world.params.lf + world.params.lr
    return np.array([1.0, max(world.ego_state[3] ** 2 / wheelbase, HALF_RANGE[0] / HALF_RANGE[1])])


def metric_dist(world: World, a: np.ndarray, b: np.ndarray) -> float:
    """|W (a - b)| in m/s^2."""
    return float(np.linalg.norm(metric_weights(world) * (np.asarray(a) - np.asarray(b))))


def random_scene(seed: int, n_others: int, curved: bool) -> World:
    """A road (straight or an arc, any orientation), the ego on it, n others near it."""
    rng = np.random.default_rng(seed)
    width = rng.uniform(3.5, 12.0)
    theta = rng.uniform(-math.pi, math.pi)
    radius = rng.uniform(60.0, 400.0) * rng.choice([-1, 1]) if curved else math.inf
    s = np.arange(-70.0, 70.1, rng.uniform(3.0, 15.0))

    def road_point(along: np.ndarray, lateral: np.ndarray | float) -> np.ndarray:
        """Point at arc length `along` and offset `lateral` (left positive) of the centre line."""
        if math.isinf(radius):
            x, y, heading = along, lateral + 0.0 * along, 0.0 * along
        else:
            heading = along / radius
            x = (radius - lateral) * np.sin(heading)
            y = radius - (radius - lateral) * np.cos(heading)
        c, sn = math.cos(theta), math.sin(theta)
        return np.stack([c * x - sn * y, sn * x + c * y], axis=-1), heading + theta

    left, _ = road_point(s, width / 2)
    right, _ = road_point(s, -width / 2)
    length = rng.uniform(3.5, 6.0)
    (ego_xy,), (ego_heading,) = road_point(np.array([0.0]), rng.uniform(-0.4, 0.4) * width)
    ego = np.array([*ego_xy, ego_heading + rng.normal(0, 0.1), rng.uniform(0.0, 30.0)])
    others = []
    for _ in range(n_others):
        along = rng.uniform(-25.0, 25.0)
        (xy,), (heading,) = road_point(np.array([along]), rng.uniform(-0.45, 0.45) * width)
        others.append([*xy, heading + rng.normal(0, 0.05), rng.uniform(0.0, 30.0),
                       rng.uniform(3.5, 12.0), rng.uniform(1.6, 2.6)])  # fmt: skip
    others_arr = np.array(others).reshape(-1, 6)
    return World(ego, length, 1.8, others_arr, left, right)
