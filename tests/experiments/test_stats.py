"""Table 3's statistics: Wilson intervals, mean intervals, per-method summaries, the table."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pabal.experiments.stats import mean_interval, summarize_method, wilson
from pabal.experiments.table import COLUMNS, markdown_table
from pabal.experiments.trials import TrialResult


@pytest.mark.parametrize(
    "k, n, low, high",
    [
        (0, 10, 0.0, 0.2775),
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        (47, 10_000, 0.00353, 0.00625),
    ],
)
def test_wilson_matches_published_values(k, n, low, high):
    i = wilson(k, n)
    assert i.value == k / n
    assert i.low == pytest.approx(low, abs=5e-5)
    assert i.high == pytest.approx(high, abs=5e-5)


@given(st.integers(1, 100_000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_contains_the_estimate(kn):
    k, n = kn
    i = wilson(k, n)
    assert 0.0 <= i.low <= i.value <= i.high <= 1.0


def test_mean_interval():
    i = mean_interval([1.0, 2.0, 3.0])
    assert i.value == 2.0
    assert i.high - i.value == pytest.approx(1.959964 * 1.0 / math.sqrt(3))
    assert math.isnan(mean_interval([]).value)


def trial(method, seed, outcome, distance=100.0, steps=100, interventions=0, infeasible=0):
    return TrialResult(
        method=method,
        seed=seed,
        outcome=outcome,
        steps=steps,
        sim_time=steps * 0.1,
        distance_m=distance,
        mean_speed=distance / (steps * 0.1),
        mean_abs_jerk=1.0,
        mean_abs_yaw_rate=0.1,
        interventions=interventions,
        infeasible=infeasible,
    )


def test_method_summary_counts_outcomes_and_distance():
    results = [
        trial("sdsac-0.5", 0, "success", interventions=4),
        trial("sdsac-0.5", 1, "collision", distance=50.0, steps=50, interventions=6, infeasible=2),
        trial("sdsac-0.5", 2, "success"),
        trial("sdsac-0.5", 3, "timeout", distance=250.0, steps=300),
    ]
    s = summarize_method("sdsac-0.5", results)
    assert s.trials == 4
    assert s.rates["success"].value == 0.5
    assert s.rates["collision"].value == 0.25
    assert s.rates["off_road"].value == 0.0
    assert s.km == pytest.approx(0.5)
    assert s.collisions_per_mkm == pytest.approx(2e6)
    assert s.interventions_per_trial == 2.5
    assert s.intervention_step_rate == pytest.approx(10 / 550)
    assert s.infeasible == 2


def test_table_has_a_row_per_method_and_the_paper_beside_it():
    summaries = [
        summarize_method("sdsac-0.5", [trial("sdsac-0.5", 0, "success", interventions=3)]),
        summarize_method("gap-acceptance", [trial("gap-acceptance", 0, "timeout")]),
    ]
    lines = markdown_table(summaries).splitlines()
    assert len(lines) == 4
    assert all(line.count(" | ") == len(COLUMNS) - 1 for line in (lines[0], *lines[2:]))
    assert "94.58 / 0.47 (15.7) / 4.95" in lines[2]
    assert "3.0 (0)" in lines[2]
    assert lines[3].startswith("| Gap acceptance") and lines[3].endswith("| – |")
