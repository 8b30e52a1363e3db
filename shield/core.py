"""`SafetyShield`: Algorithm 1's online correction, a sequential QP over the barrier constraints."""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from enum import Enum

import numpy as np

from pabal.shield.constraints import BarrierModel
from pabal.shield.dynamics import ACTION_HIGH, ACTION_LOW
from pabal.shield.geometry import CircleCover, RoadEdges
from pabal.shield.qp import QpSolver
from pabal.shield.world import OTHER_LENGTH, OTHER_WIDTH, World

# Exact-penalty weight on the shared slack (cost units per metre of violation); a correction
# across the whole box costs at most 8, so any reachable reduction of violation wins.
SLACK_PENALTY = 1e4
# Linearised rows are tightened by this much (m), so that converged iterates land just inside.
TIGHTENING = 1e-5
# A constraint within this much (m) of its bound counts as active in `ShieldResult.n_active`.
ACTIVE_TOL = 1e-4
# Linearised rows that stay below -PRUNE_TOL (m) everywhere in the box cannot bind: dropped.
PRUNE_TOL = 1e-4
# The SQP stops after a step shorter than this (in box fractions) to a feasible point, or one
# the trust region did not cut whose QP needed slack (an infeasible scene's least violation).
STEP_TOL = 1e-2
# A step to a feasible point that lowers the merit by less than this share of it ends the SQP.
MERIT_TOL = 1e-4
# A QP's answer this near (box fractions) to its linearisation point is no move at all.
MIN_STEP = 1e-6
# A QP's slack above this (m) means it needed one: more than the solver's own tolerance.
SLACK_NEEDED = 1e-6
# Initial half-width of the SQP's box trust region, in box fractions (the box is [-1, 1]^2).
TRUST_RADIUS = 1.0
# The SQP from a* hands over to the grid scan once one of its QPs needs more slack than this
# (m): no action within its trust region meets the linearised constraints, which is how a local
# solve into a violating local minimum starts (bench/bench_shield.py: the tail's second SQPs).
GIVE_UP_SLACK = 1e-3
# Start points for the global scan, in box fractions: a few accelerations times a fine set of
# wheel angles, since the wheel angle is what moves the ego sideways within one step.
_GRID_AX = np.array([-1.0, 0.0, 1.0])
_GRID_DELTA = np.linspace(-1.0, 1.0, 31)
# Shapes of the `World` arrays; -1 is any length.
_SHAPES = {"ego_state": (4,), "others": (-1, 6), "left_edge": (-1, 2), "right_edge": (-1, 2)}


class Status(Enum):
    """What the shield did with the policy's action."""

    UNCHANGED = "unchanged"  # a* met every barrier constraint and the bounds: returned as is
    CORRECTED = "corrected"  # replaced by a nearby action that meets every constraint
    INFEASIBLE = "infeasible"  # no action found that meets them all: least worst violation


@dataclass(frozen=True)
class ShieldResult:
    """The action to apply and how it was obtained.

    action         (2,) [a_x, delta] within the action bounds (a* itself when unchanged)
    status         see `Status`
    max_violation  max_c g_c(action) in m: <= 0 unless infeasible
    n_active       constraints within ACTIVE_TOL (1e-4 m) of their bound at `action`
    n_constraints  6 (6NK + 2), K = 1 + len(lookahead)
    iterations     SQP iterations over all start points (0 when unchanged)
    solve_ms       wall time of the whole `correct` call
    """

    action: np.ndarray
    status: Status
    max_violation: float
    n_active: int
    n_constraints: int
    iterations: int
    solve_ms: float


@dataclass(frozen=True)
class _Target:
    """The policy's action in box-fraction units and the metric's weights there."""

    u_star: np.ndarray
    weight: np.ndarray
    u_low: np.ndarray  # this call's box, in the same units
    u_high: np.ndarray

    def dist(self, u: np.ndarray) -> float:
        """Squared weighted distance from a*."""
        return float((u - self.u_star) ** 2 @ self.weight)


@dataclass
class _Best:
    """Best point seen over all SQP iterates: the nearest feasible one, else the least violating."""

    u: np.ndarray | None = None
    g: np.ndarray | None = None
    feasible: bool = False
    dist: float = np.inf
    violation: float = np.inf

    def offer(self, u: np.ndarray, g: np.ndarray, dist: float, violation: float) -> None:
        """Keep (u, g) if it is feasible and nearer, or if nothing feasible is known yet and it
        violates less."""
        feasible = violation <= 0.0
        if feasible:
            better = not self.feasible or dist < self.dist
        else:
            better = not self.feasible and violation < self.violation
        if better:
            self.u, self.g, self.feasible = u, g, feasible
            self.dist, self.violation = dist, violation


class SafetyShield:
    """Maps a policy action to the nearest action that keeps every barrier constraint.

    lam          the barrier rate lambda in (0, 1], Eq. (16); smaller is more conservative
    action_low   bounds of the action box [a_x, delta]; the result always lies inside
    action_high
    footprint    False: circles of radius L/6 as in the paper; True: radius
                 sqrt((L/6)^2 + (W/2)^2), so that the circles cover each vehicle's L x W
                 rectangle (for envs that judge collisions and road departures on rectangles,
                 as `pabal/OnRampMerge-v0` does)
    margin       extra radius (m) added to every circle, 0 as in the paper
    lookahead    look-ahead times (s, each > 0) after the next step at which the
                 ego-to-vehicle constraints also hold, the ego going on from f(s, a) at
                 constant speed and heading and the others at constant velocity; () as in
                 the paper (the next step only)
    max_iter     SQP iterations per start point
    history      number of recent calls kept for the latency percentiles
    """

    def __init__(
        self,
        lam: float = 0.5,
        *,
        action_low: np.ndarray = ACTION_LOW,
        action_high: np.ndarray = ACTION_HIGH,
        footprint: bool = False,
        margin: float = 0.0,
        lookahead: tuple[float, ...] = (),
        max_iter: int = 8,
        history: int = 10_000,
    ) -> None:
        low = np.asarray(action_low, dtype=float)
        high = np.asarray(action_high, dtype=float)
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"lam must be in (0, 1], got {lam}")
        if low.shape != (2,) or high.shape != (2,) or not np.all(np.isfinite([low, high])):
            raise ValueError("action bounds must be finite arrays of shape (2,)")
        if not np.all(low < high):
            raise ValueError("action_low must be below action_high")
        if not (np.isfinite(margin) and margin >= 0.0):
            raise ValueError(f"margin must be finite and >= 0, got {margin}")
        if not all(math.isfinite(t) and t > 0.0 for t in lookahead):
            raise ValueError(f"lookahead times must be finite and > 0 s, got {lookahead}")
        if max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        self.lam = float(lam)
        self.cover = CircleCover(footprint=bool(footprint), margin=float(margin))
        self.lookahead = tuple(sorted({float(t) for t in lookahead}))
        self.max_iter = int(max_iter)
        self.action_low, self.action_high = low, high
        self._mid, self._half = (high + low) / 2.0, (high - low) / 2.0
        self._grid = np.stack(np.meshgrid(_GRID_AX, _GRID_DELTA, indexing="ij"), -1).reshape(-1, 2)
        self._grid_actions = self._to_action(self._grid)
        self._qp = QpSolver(SLACK_PENALTY, TIGHTENING)
        self._times = np.zeros(history)
        self._road_cache: tuple[tuple[bytes, bytes, int], RoadEdges] | None = None
        self.reset_metrics()
        _compile()

    def correct(self, world: World, action: np.ndarray) -> ShieldResult:
        """The safe action for `world` given the policy's action a* (Algorithm 1, online part).

        Raises ValueError on NaN, inf or ill-shaped input; never on an infeasible scene.
        """
        start = time.perf_counter()
        a_star = check_action(action)
        check_world(world)
        if world.reachable is not None:  # what the vehicle does anyway: not a correction
            a_star = np.clip(a_star, world.reachable[0], world.reachable[1])
        accel_max = max(self.action_high[0], a_star[0])
        road = self._road(world)
        model = BarrierModel.build(world, road, self.lam, self.cover, accel_max, self.lookahead)
        g, jac = model.linearise(a_star)
        low, high = self._box(world)
        in_box = bool(np.all(a_star >= low) and np.all(a_star <= high))
        if in_box and g.max() <= 0.0:
            return self._finish(a_star, g, Status.UNCHANGED, 0, start)
        u_star, u_low, u_high = ((a - self._mid) / self._half for a in (a_star, low, high))
        target = _Target(u_star, self._weight(world), u_low, u_high)
        best, iterations = self._search(model, target, (g, jac) if in_box else None)
        # Every start point is offered to `best`: it holds one unless the violations were NaN.
        assert best.u is not None and best.g is not None
        status = Status.CORRECTED if best.feasible else Status.INFEASIBLE
        return self._finish(self._to_action(best.u), best.g, status, iterations, start)

    def _box(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """This call's action box: the shield's, narrowed to what the world says is reachable."""
        if world.reachable is None:
            return self.action_low, self.action_high
        low = np.clip(world.reachable[0], self.action_low, self.action_high)
        high = np.clip(world.reachable[1], low, self.action_high)
        return low, high

    def _road(self, world: World) -> RoadEdges:
        """The segments of the world's edges, rebuilt only when the polylines change."""
        key = (world.left_edge.tobytes(), world.right_edge.tobytes(), len(world.left_edge))
        if self._road_cache is None or self._road_cache[0] != key:
            self._road_cache = (key, RoadEdges.build(world.left_edge, world.right_edge))
        return self._road_cache[1]

    def metrics(self) -> dict[str, float]:
        """Cumulative counters and latency percentiles since the last `reset_metrics`."""
        n = min(self._calls, len(self._times))
        times = self._times[:n] if n else np.zeros(1)
        calls = max(self._calls, 1)
        return {
            "shield/calls": float(self._calls),
            "shield/interventions": float(self._interventions),
            "shield/infeasible": float(self._infeasible),
            "shield/intervention_rate": self._interventions / calls,
            "shield/infeasible_rate": self._infeasible / calls,
            "shield/sqp_iterations_mean": self._iterations / max(self._interventions, 1),
            "shield/solve_ms_mean": float(times.mean()),
            "shield/solve_ms_p50": float(np.percentile(times, 50)),
            "shield/solve_ms_p99": float(np.percentile(times, 99)),
            "shield/solve_ms_max": float(times.max()),
        }

    def reset_metrics(self) -> None:
        """Zero the counters and the latency history."""
        self._calls = self._interventions = self._infeasible = self._iterations = 0

    def metric(self, world: World) -> np.ndarray:
        """W of the correction's metric |W (a - a*)|, in m/s^2 per unit of [a_x, delta].

        A wheel-angle change weighs as the lateral acceleration it causes at the ego's speed,
        a_y = v^2 tan(delta) / (lf + lr) ~ v^2 delta / (lf + lr), against m/s^2 of a_x; never
        less than the ratio of the action ranges, the metric of the normalised action box,
        which it becomes at low speed (below about 3.6 m/s with the default bounds).
        """
        p = world.params
        w_delta = max(world.ego_state[3] ** 2 / (p.lf + p.lr), self._half[0] / self._half[1])
        return np.array([1.0, w_delta])

    def _weight(self, world: World) -> np.ndarray:
        """`metric` in the SQP's box-fraction units u = (a - mid) / half, scaled to max 1."""
        scale = self.metric(world) * self._half
        return (scale / scale.max()) ** 2

    def _search(
        self,
        model: BarrierModel,
        target: _Target,
        at_star: tuple[np.ndarray, np.ndarray] | None,
    ) -> tuple[_Best, int]:
        """SQP from a* (linearised there as `at_star` when a* is in the box); if that finds no
        safe action, a second SQP from the nearest safe point of a grid scan, or else from
        the grid's least violating point.

        The safe set is not convex (an obstacle can be passed on either side), so a local
        solve from a* can end in a violating local minimum while a safe action exists.
        """
        best = _Best()
        start = np.clip(target.u_star, target.u_low, target.u_high)
        iterations = self._sqp(model, target, start, best, at_star, give_up=GIVE_UP_SLACK)
        if best.feasible:
            return best, iterations
        grid, grid_actions = self._grid_in(target)
        violation = model.max_violation_batch(grid_actions)
        feasible = violation <= 0.0
        if feasible.any():
            dist = (grid - target.u_star) ** 2 @ target.weight
            j = int(np.argmin(np.where(feasible, dist, np.inf)))
        else:
            j = int(np.argmin(violation))
        if feasible[j] or violation[j] < best.violation:
            iterations += self._sqp(model, target, grid[j], best)
        return best, iterations

    def _grid_in(self, target: _Target) -> tuple[np.ndarray, np.ndarray]:
        """The scan's grid (box-fraction units) and its actions, squeezed into the call's box."""
        if np.all(target.u_low <= -1.0) and np.all(target.u_high >= 1.0):
            return self._grid, self._grid_actions
        grid = np.clip(self._grid, target.u_low, target.u_high)
        return grid, self._to_action(grid)

    def _sqp(
        self,
        model: BarrierModel,
        target: _Target,
        u: np.ndarray,
        best: _Best,
        at_start: tuple[np.ndarray, np.ndarray] | None = None,
        give_up: float = np.inf,
    ) -> int:
        """Trust-region SQP from u on the exact-penalty merit |u - u*|_W^2 + rho max(0, max g).

        Each QP linearises Eq. (16) at the iterate inside a box trust region; a step is taken
        if the true merit falls by at least a tenth of what the QP predicted, else the region
        shrinks. Every trial point is checked against all true nonlinear constraints before
        `best` may take it. `at_start` is g and its Jacobian at u if already known; the solve
        stops when a QP needs more slack than `give_up`.
        """
        g, jac = at_start if at_start is not None else model.linearise(self._to_action(u))
        merit = self._offer(best, target, u, g)
        radius = TRUST_RADIUS
        for iteration in range(1, self.max_iter + 1):
            low, high = np.maximum(u - radius, target.u_low), np.minimum(u + radius, target.u_high)
            jac_u = jac * self._half
            keep = _reachable(g, jac_u, u, low, high)
            solved = self._qp.solve(
                target.u_star, target.weight, u, g[keep], jac_u[keep], low, high
            )
            if solved is None:
                return iteration
            trial, slack = np.minimum(np.maximum(solved[0], low), high), solved[1]
            if slack > give_up:
                return iteration
            predicted = merit - (target.dist(trial) + SLACK_PENALTY * slack)
            step = float(np.max(np.abs(trial - u)))
            # No decrease the QP can resolve, or no move beyond its precision (as at a corner).
            if predicted <= 1e-12 * max(merit, 1.0) or step < MIN_STEP:
                return iteration
            g_trial, jac_trial = model.linearise(self._to_action(trial))
            merit_trial = self._offer(best, target, trial, g_trial)
            decrease = merit - merit_trial
            if decrease >= 0.1 * predicted:
                u, g, jac, merit = trial, g_trial, jac_trial, merit_trial
                feasible = g.max(initial=-np.inf) <= 0.0
                # Near a solution the steps shrink quadratically: after a short step to a
                # feasible point, or one the trust region did not cut short whose QP needed
                # slack (no action near meets the linearised rows: a least violation is being
                # refined), the next one would not move the action noticeably. A feasible
                # step that barely lowered the merit moved along a direction it does not weigh.
                if (feasible and decrease < MERIT_TOL * merit) or (
                    step < STEP_TOL
                    and (feasible or (slack > SLACK_NEEDED and step < 0.99 * radius))
                ):
                    return iteration
                radius = min(2.0 * radius, 2.0) if step >= 0.99 * radius else radius
            else:
                radius = 0.25 * step
        return self.max_iter

    @staticmethod
    def _offer(best: _Best, target: _Target, u: np.ndarray, g: np.ndarray) -> float:
        """Hand u to `best` and return its merit, with the QP's tightened rows."""
        dist, violation = target.dist(u), float(g.max(initial=-np.inf))
        best.offer(u, g, dist, violation)
        return dist + SLACK_PENALTY * max(violation + TIGHTENING, 0.0)

    def _to_action(self, u: np.ndarray) -> np.ndarray:
        a = self._mid + self._half * u
        return np.minimum(np.maximum(a, self.action_low), self.action_high)

    def _finish(
        self, action: np.ndarray, g: np.ndarray, status: Status, iterations: int, start: float
    ) -> ShieldResult:
        solve_ms = (time.perf_counter() - start) * 1e3
        self._times[self._calls % len(self._times)] = solve_ms
        self._calls += 1
        if status is not Status.UNCHANGED:
            self._interventions += 1
            self._iterations += iterations
        if status is Status.INFEASIBLE:
            self._infeasible += 1
        return ShieldResult(
            action=action,
            status=status,
            max_violation=float(g.max(initial=-np.inf)),
            n_active=int(np.count_nonzero(g > -ACTIVE_TOL)),
            n_constraints=len(g),
            iterations=iterations,
            solve_ms=solve_ms,
        )


@functools.cache
def _compile() -> None:
    """Run the compiled loops once, on a curved road: numba compiles them (or loads them from
    its cache) at the first shield's construction, not inside the first correction a caller
    times, which took 0.2-0.4 s so (seconds with no cache) and made its `solve_ms_p99` that.
    Every scene hands the loops the same types."""
    xs = np.linspace(-60.0, 60.0, 13)
    left, right = (np.stack([xs, y + 1e-3 * xs**2], axis=1) for y in (7.5, 0.0))
    others = np.array([[6.0, 3.75, 0.0, 5.0, 5.0, 1.9]])  # a car just ahead
    world = World(np.array([0.0, 3.75, 0.0, 20.0]), 5.0, 1.9, others, left, right)
    road = RoadEdges.build(left, right)
    model = BarrierModel.build(world, road, 0.5, CircleCover(), float(ACTION_HIGH[0]))
    model.linearise(np.zeros(2))
    model.max_violation_batch(np.zeros((1, 2)))


def _reachable(
    g: np.ndarray, jac_u: np.ndarray, u: np.ndarray, low: np.ndarray, high: np.ndarray
) -> np.ndarray:
    """Rows whose linearisation can reach -PRUNE_TOL somewhere in the QP's box [low, high].

    The maximum over the box of g + J (v - u) is g + J (centre - u) + |J| half-width; a row
    below zero there is slack at every QP solution, so dropping it leaves the QP as it was.
    """
    centre, half = 0.5 * (high + low) - u, 0.5 * (high - low)
    return g + jac_u @ centre + np.abs(jac_u) @ half > -PRUNE_TOL


def check_action(action: np.ndarray) -> np.ndarray:
    """The action as a float64 copy of shape (2,); NaN, inf or another shape is a ValueError."""
    a = np.array(action, dtype=np.float64)
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,) [a_x, delta], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action contains NaN or inf: {a}")
    return a


def check_world(world: World) -> None:
    """Reject NaN, inf and ill-shaped fields with a message that names the field."""
    for name, shape in _SHAPES.items():
        arr = getattr(world, name)
        if not isinstance(arr, np.ndarray) or arr.ndim != len(shape) or arr.shape[-1] != shape[-1]:
            raise ValueError(f"world.{name} must be an array of shape {shape} (-1: any)")
    arrays = [getattr(world, name).ravel() for name in _SHAPES]
    if not np.isfinite(np.concatenate(arrays)).all():
        bad = next(n for n, a in zip(_SHAPES, arrays, strict=True) if not np.isfinite(a).all())
        raise ValueError(f"world.{bad} contains NaN or inf")
    for name in ("left_edge", "right_edge"):
        if len(getattr(world, name)) < 2:
            raise ValueError(f"world.{name} needs at least two points")
    p = world.params
    for name, value in [("ego_length", world.ego_length), ("ego_width", world.ego_width),
                        ("params.lf", p.lf), ("params.lr", p.lr), ("params.dt", p.dt)]:  # fmt: skip
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"world.{name} must be finite and > 0, got {value}")
    if (world.others[:, OTHER_LENGTH : OTHER_WIDTH + 1] <= 0.0).any():
        raise ValueError("world.others lengths and widths must be > 0")
    if world.reachable is not None:
        _check_reachable(world.reachable)


def _check_reachable(reachable: tuple[np.ndarray, np.ndarray]) -> None:
    try:
        low, high = (np.asarray(b, dtype=float) for b in reachable)
    except (TypeError, ValueError):
        raise ValueError("world.reachable must be (low, high), arrays of shape (2,)") from None
    if low.shape != (2,) or high.shape != (2,) or not np.isfinite([low, high]).all():
        raise ValueError("world.reachable must be (low, high), finite arrays of shape (2,)")
    if (low > high).any():
        raise ValueError(f"world.reachable: low {low} exceeds high {high}")
