"""Latency of the safety shield with 8 surrounding vehicles (300 constraints), against cvxpy.

Usage: python bench/bench_shield.py [--scenes 2000] [--cvxpy-scenes 200] [--repeats 5]
                                    [--curved] [--seed 0] [--tight 0] [--far 0]

Scenes: a three-lane highway (lanes 3.75 m, edge points every 5 m), straight, or with
--curved an arc of 300 m radius, with the ego in a random lane and the paper's 8 neighbours
(leader and follower in its lane and both adjacent ones, plus one more ahead in each adjacent
lane, wrapped into the road when the ego is in an outer lane), random gaps and speeds, and a
random policy action a* in the bounds; with --tight F a share F of the scenes puts the
leader in the ego's lane 0.2-2 m ahead and slower, so that no action meets the barrier (the
infeasible case); with --far F a share F puts every neighbour 40-80 m away, beyond anything
one step can reach ("nothing near", the cheap case). The same correction (the same SQP,
starts and stopping rule) is timed in four ways, each call the best of --repeats runs to keep
other processes on this shared machine out of the figures:

    shield                `SafetyShield.correct` as shipped (rows that cannot bind pruned)
    shield, no pruning    every QP carries all 300 constraint rows, still Clarabel directly
    cvxpy, default solver every QP with all 300 rows stated in cvxpy (DPP parameters, compiled
                          once) and solved by cvxpy's default solver for it
    cvxpy, Clarabel       the same cvxpy problem solved by Clarabel

Percentiles are over the calls that needed a correction (status corrected or infeasible), the
part a 1 ms budget is about, and over all calls; for the shipped shield and its look-ahead also
per status of the answer (unchanged, corrected, infeasible) and per kind of scene (random,
tight, far).
"""

from __future__ import annotations

import argparse
import time
import warnings

import cvxpy as cp
import numpy as np

from pabal.experiments.methods import SHIELD_LOOKAHEAD
from pabal.shield import SafetyShield, Status, World
from pabal.shield import core as shield_core

LANE = 3.75
N_LANES = 3
CURVE_RADIUS = 300.0


def make_scene(
    rng: np.random.Generator, curved: bool = False, tight: bool = False, far: bool = False
) -> tuple[World, np.ndarray]:
    """One random highway scene with 8 neighbours and a random action in the bounds; `tight`:
    the leader in the ego's lane 0.2-2 m ahead and 5-15 m/s slower, which no action can
    keep clear of in one step (the infeasible case); `far`: every neighbour 40-80 m away."""
    lane = int(rng.integers(N_LANES))
    ego_v = rng.uniform(12.0, 30.0)
    ego = np.array(
        [0.0, (lane + 0.5) * LANE + rng.uniform(-0.6, 0.6), rng.normal(0.0, 0.03), ego_v]
    )
    others = []
    for offset, ahead in [(0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1), (-1, 1), (1, 1)]:
        other_lane = (lane + offset) % N_LANES
        length = rng.uniform(4.0, 6.0)
        gap = rng.uniform(2.0, 35.0) if offset == 0 else rng.uniform(-4.0, 35.0)
        if len(others) >= 6:
            gap += 25.0
        v = max(ego_v + rng.normal(0.0, 4.0), 0.0)
        if far:
            gap = rng.uniform(40.0, 80.0)
        if tight and not others:  # the first row is the leader in the ego's lane
            gap, v = rng.uniform(0.2, 2.0), max(ego_v - rng.uniform(5.0, 15.0), 0.0)
        x = ahead * (gap + (5.0 + length) / 2.0)
        y = (other_lane + 0.5) * LANE + rng.normal(0.0, 0.3)
        others.append([x, y, rng.normal(0.0, 0.02), v, length, 1.9])
    xs = np.arange(-120.0, 121.0, 5.0)
    left = np.stack([xs, np.full_like(xs, N_LANES * LANE)], axis=1)
    right = np.stack([xs, np.zeros_like(xs)], axis=1)
    others = np.array(others)
    if curved:
        ego[:3] = _bend(ego[:3])
        others[:, :3] = _bend(others[:, :3])
        left, right = _bend(left)[:, :2], _bend(right)[:, :2]
    world = World(ego, 5.0, 1.9, others, left, right)
    action = rng.uniform([-3.0, -0.7], [3.0, 0.7])
    return world, action


def _bend(pose: np.ndarray) -> np.ndarray:
    """Map [x, y(, phi)] rows of the straight road onto a left-hand arc of CURVE_RADIUS."""
    x, y = pose[..., 0], pose[..., 1]
    angle = x / CURVE_RADIUS
    out = np.stack(
        [
            (CURVE_RADIUS - y) * np.sin(angle),
            CURVE_RADIUS - (CURVE_RADIUS - y) * np.cos(angle),
            (pose[..., 2] if pose.shape[-1] > 2 else 0.0) + angle,
        ],
        axis=-1,
    )
    return out[..., : max(pose.shape[-1], 2)]


class CvxpyQp:
    """The shield's QP (see `pabal.shield.qp`) stated in cvxpy with parameters (DPP, so it is
    compiled once per row count) and solved by `solver`, cvxpy's default when None."""

    def __init__(self, solver: str | None = None) -> None:
        self._solver = solver
        self._problems: dict[int, tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]] = {}
        self.solver_name = ""

    def solve(
        self,
        u_star: np.ndarray,
        weight: np.ndarray,
        u_k: np.ndarray,
        g: np.ndarray,
        jac: np.ndarray,
        low: np.ndarray,
        high: np.ndarray,
    ) -> tuple[np.ndarray, float] | None:
        """Same arguments and answer as `pabal.shield.qp.QpSolver.solve`."""
        m = len(g)
        if m not in self._problems:
            self._problems[m] = self._build(m)
        problem, params, x = self._problems[m]
        params["jac"].value = jac
        params["rhs"].value = jac @ u_k - g - shield_core.TIGHTENING
        params["weight"].value = weight
        params["linear"].value = weight * u_star
        params["low"].value = low
        params["high"].value = high
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # OSQP's "may be inaccurate" at its iteration limit
            problem.solve(solver=self._solver)
        self.solver_name = problem.solver_stats.solver_name
        if x.value is None:
            return None
        return np.asarray(x.value[:2]), max(float(x.value[2]), 0.0)

    @staticmethod
    def _build(m: int) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        x = cp.Variable(3)
        params = {
            "jac": cp.Parameter((m, 2)),
            "rhs": cp.Parameter(m),
            "weight": cp.Parameter(2, nonneg=True),
            "linear": cp.Parameter(2),
            "low": cp.Parameter(2),
            "high": cp.Parameter(2),
        }
        u, t = x[:2], x[2]
        # sum_m w_m (u_m - u*_m)^2 up to a constant, written so that it stays DPP.
        distance = cp.sum(cp.multiply(params["weight"], cp.square(u))) - 2 * params["linear"] @ u
        objective = distance + shield_core.SLACK_PENALTY * t
        constraints = [u >= params["low"], u <= params["high"], t >= 0]
        if m:
            constraints.append(params["jac"] @ u - t <= params["rhs"])
        return cp.Problem(cp.Minimize(objective), constraints), params, x


def _keep_all(g: np.ndarray, *_: np.ndarray) -> np.ndarray:
    """Stands in for `core._reachable`: every row goes into every QP."""
    return np.ones(len(g), dtype=bool)


def _time(
    shield: SafetyShield, scenes: list[tuple[World, np.ndarray]], repeats: int
) -> tuple[np.ndarray, np.ndarray, list[Status]]:
    """Per scene: the best of `repeats` calls (ms), whether a correction was needed, and the
    status of the answer."""
    for world, action in scenes[:20]:
        shield.correct(world, action)
    times, statuses = [], []
    for world, action in scenes:
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            result = shield.correct(world, action)
            best = min(best, time.perf_counter() - start)
        times.append(best * 1e3)
        statuses.append(result.status)
    needed = np.array([st is not Status.UNCHANGED for st in statuses], dtype=bool)
    return np.array(times), needed, statuses


def print_by_status(name: str, times: np.ndarray, statuses: list[Status]) -> None:
    """p50 / p99 / max of one row's calls, per status of the answer."""
    cells = []
    for status in Status:
        t = times[np.array([st is status for st in statuses], dtype=bool)]
        if len(t):
            cells.append(
                f"{status.value} {len(t)}: {np.percentile(t, 50):.3f} / "
                f"{np.percentile(t, 99):.3f} / {t.max():.3f}"
            )
    print(f"{name:<34}" + "; ".join(cells))


def print_by_kind(name: str, times: np.ndarray, kinds: np.ndarray) -> None:
    """p50 / p99 / max of one row's calls, per kind of scene."""
    cells = [
        f"{kind} {np.sum(kinds == kind)}: {np.percentile(times[kinds == kind], 50):.3f} / "
        f"{np.percentile(times[kinds == kind], 99):.3f} / {times[kinds == kind].max():.3f}"
        for kind in ("random", "tight", "far")
        if np.any(kinds == kind)
    ]
    print(f"{name:<34}" + "; ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--scenes", type=int, default=2000)
    parser.add_argument("--cvxpy-scenes", type=int, default=200)
    parser.add_argument("--curved", action="store_true", help="an arc instead of a straight road")
    parser.add_argument("--repeats", type=int, default=5, help="best of this many calls")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--tight", type=float, default=0.0, help="share of scenes with a leader too close (0-1)"
    )
    parser.add_argument(
        "--far", type=float, default=0.0, help="share of scenes with nothing within reach (0-1)"
    )
    args = parser.parse_args()
    if args.scenes < 1 or args.cvxpy_scenes < 0 or args.repeats < 1:
        parser.error("--scenes and --repeats must be at least 1, --cvxpy-scenes at least 0")
    if not (0.0 <= args.tight <= 1.0 and 0.0 <= args.far <= 1.0 and args.tight + args.far <= 1):
        parser.error("--tight and --far must be shares between 0 and 1, together at most 1")
    rng = np.random.default_rng(args.seed)
    kinds = rng.choice(
        ["random", "tight", "far"], args.scenes, p=[1 - args.tight - args.far, args.tight, args.far]
    )
    scenes = [make_scene(rng, args.curved, k == "tight", k == "far") for k in kinds]

    shield = SafetyShield(lam=0.5)
    rows = [("shield", *_time(shield, scenes, args.repeats))]
    metrics = shield.metrics()
    ahead = SafetyShield(lam=0.5, lookahead=SHIELD_LOOKAHEAD)
    label = f"shield, look-ahead {', '.join(map(str, SHIELD_LOOKAHEAD))} s"
    rows.append((label, *_time(ahead, scenes, args.repeats)))
    prune = shield_core._reachable
    shield_core._reachable = _keep_all
    try:
        rows.append(("shield, no pruning", *_time(SafetyShield(0.5), scenes, args.repeats)))
        baselines = [("cvxpy, default solver", None), ("cvxpy, Clarabel", cp.CLARABEL)]
        for label, solver in baselines if args.cvxpy_scenes > 0 else []:
            baseline = SafetyShield(0.5)
            baseline._qp = CvxpyQp(solver)
            times, needed, statuses = _time(baseline, scenes[: args.cvxpy_scenes], args.repeats)
            rows.append((f"{label} ({baseline._qp.solver_name})", times, needed, statuses))
    finally:
        shield_core._reachable = prune

    needed = rows[0][2]
    road = "an arc of 300 m radius" if args.curved else "a straight road"
    print(f"{args.scenes} scenes on {road}, 8 neighbours, 300 constraints, lambda = 0.5")
    print(
        f"corrections needed: {needed.mean():.1%}; infeasible: "
        f"{metrics['shield/infeasible_rate']:.1%} of calls; "
        f"SQP iterations per correction: {metrics['shield/sqp_iterations_mean']:.2f}"
    )
    print(f"cvxpy rows: the first {args.cvxpy_scenes} scenes; best of {args.repeats} per call")
    print(f"{'ms per call, corrections':<34}{'p50':>8}{'p99':>8}{'max':>8}   all calls: p50, p99")
    for name, times, mask, _ in rows:
        c = times[mask]
        print(
            f"{name:<34}{np.percentile(c, 50):8.3f}{np.percentile(c, 99):8.3f}{c.max():8.3f}"
            f"   {np.percentile(times, 50):.3f}, {np.percentile(times, 99):.3f}"
        )
    print(f"{'ms per call by answer':<34}status calls: p50 / p99 / max")
    for name, times, _, statuses in rows[:2]:
        print_by_status(name, times, statuses)
    print(f"{'ms per call by scene':<34}kind calls: p50 / p99 / max")
    for name, times, _, _ in rows[:2]:
        print_by_kind(name, times, kinds)
    ours = rows[0][1][needed]
    for name, times, mask, _ in rows[3:]:
        for q in (50, 99):
            ratio = np.percentile(times[mask], q) / np.percentile(ours, q)
            print(f"{name} / shield at p{q}: {ratio:.1f}x")


if __name__ == "__main__":
    main()
