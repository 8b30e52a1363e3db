"""Table 3's statistics over trials: outcome rates with Wilson 95% intervals, means with
normal-approximation 95% intervals, and collisions per million kilometres driven."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from pabal.experiments.trials import TrialResult

Z95 = 1.959964
OUTCOMES = ("success", "collision", "off_road", "accel_lane_end", "timeout")


@dataclass(frozen=True)
class Interval:
    value: float
    low: float
    high: float


def wilson(successes: int, n: int) -> Interval:
    """Wilson's score interval: sound near 0 and 1, where collisions rates live."""
    if n == 0:
        return Interval(math.nan, math.nan, math.nan)
    p = successes / n
    centre = (p + Z95**2 / (2 * n)) / (1 + Z95**2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / (1 + Z95**2 / n)
    return Interval(p, max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))


def mean_interval(values: Sequence[float]) -> Interval:
    n = len(values)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan)
    mean = sum(values) / n
    if n == 1:
        return Interval(mean, mean, mean)
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = Z95 * sd / math.sqrt(n)
    return Interval(mean, mean - half, mean + half)


@dataclass(frozen=True)
class MethodSummary:
    method: str
    trials: int
    rates: dict[str, Interval]  # every outcome in OUTCOMES (and any other the env reported)
    collisions_per_mkm: float
    km: float
    mean_speed: Interval
    mean_abs_jerk: Interval
    mean_abs_yaw_rate: Interval
    interventions_per_trial: float
    intervention_step_rate: float
    infeasible: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def summarize_method(method: str, results: Sequence[TrialResult]) -> MethodSummary:
    n = len(results)
    counts = Counter(r.outcome for r in results)
    names = [*OUTCOMES, *sorted(set(counts) - set(OUTCOMES))]
    km = sum(r.distance_m for r in results) / 1000.0
    steps = sum(r.steps for r in results)
    interventions = sum(r.interventions for r in results)
    return MethodSummary(
        method=method,
        trials=n,
        rates={o: wilson(counts[o], n) for o in names},
        collisions_per_mkm=counts["collision"] / km * 1e6 if km else math.nan,
        km=km,
        mean_speed=mean_interval([r.mean_speed for r in results]),
        mean_abs_jerk=mean_interval([r.mean_abs_jerk for r in results]),
        mean_abs_yaw_rate=mean_interval([r.mean_abs_yaw_rate for r in results]),
        interventions_per_trial=interventions / n if n else math.nan,
        intervention_step_rate=interventions / steps if steps else math.nan,
        infeasible=sum(r.infeasible for r in results),
    )
