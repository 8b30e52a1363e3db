"""Table 3 as markdown: our figures with 95% intervals, the paper's beside them."""

from __future__ import annotations

import math
from collections.abc import Sequence

from pabal.experiments.methods import BY_NAME, PAPER_TABLE_3
from pabal.experiments.stats import Interval, MethodSummary

COLUMNS = (
    "Method",
    "Trials",
    "Success %",
    "Collision % (per 10⁶ km)",
    "Timeout %",
    "Off road %",
    "Lane end %",
    "Speed m/s",
    "\\|jerk\\| m/s³",
    "\\|yaw rate\\| rad/s",
    "Shield interventions per trial (infeasible)",
    "Paper: success / collision (per 10⁶ km) / timeout %",
)


def _pct(i: Interval) -> str:
    if math.isnan(i.value):
        return "–"
    return f"{100 * i.value:.2f} [{100 * i.low:.2f}, {100 * i.high:.2f}]"


def _mean(i: Interval, digits: int) -> str:
    return "–" if math.isnan(i.value) else f"{i.value:.{digits}f} ± {i.high - i.value:.{digits}f}"


def _paper(method: str) -> str:
    row = PAPER_TABLE_3.get(method)
    if row is None:
        return "–"
    return (
        f"{row.success:.2f} / {row.collision:.2f} ({row.collisions_per_mkm:g}) / {row.timeout:.2f}"
    )


def _shield(s: MethodSummary) -> str:
    if BY_NAME[s.method].lam is None:
        return "–"
    return f"{s.interventions_per_trial:.1f} ({s.infeasible})"


def row(s: MethodSummary) -> str:
    per_mkm = "–" if math.isnan(s.collisions_per_mkm) else f"{s.collisions_per_mkm:.1f}"
    cells = [
        BY_NAME[s.method].label,
        str(s.trials),
        _pct(s.rates["success"]),
        f"{_pct(s.rates['collision'])} ({per_mkm})",
        _pct(s.rates["timeout"]),
        _pct(s.rates["off_road"]),
        _pct(s.rates["accel_lane_end"]),
        _mean(s.mean_speed, 2),
        _mean(s.mean_abs_jerk, 2),
        _mean(s.mean_abs_yaw_rate, 3),
        _shield(s),
        _paper(s.method),
    ]
    return "| " + " | ".join(cells) + " |"


def markdown_table(summaries: Sequence[MethodSummary]) -> str:
    header = "| " + " | ".join(COLUMNS) + " |"
    separator = "|" + "---|" * len(COLUMNS)
    return "\n".join([header, separator, *(row(s) for s in summaries)]) + "\n"
