"""`pabal curves`: Fig. 2, training curves over seeds from run directories.

Each run contributes its evaluations against updates: `eval/score` (the paper's mean of the best
3 of 5 deterministic episodes) and, where the env reports outcomes, `eval/success_rate` on the
validation scenes, in a panel of its own; runs are grouped by whether they trained with r_safe
and with which share of exploring starts. Evaluations are points on each run's evaluation
interval (`eval_series`), so runs whose evaluator scored 35,001 and 35,002 meet at 35,000. At
each point the curve is the mean over the group's seeds and the band the 95% Student-t
interval of that mean, for rates cut to [0, 1].
The budget actually run is written on the figure.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from scipy import stats as scipy_stats

from pabal import metrics
from pabal.inputs import InputError
from pabal.monitor.summary import SummaryError, eval_series, read_config, read_rows, summarize

METRICS = {  # metrics.csv name -> axis label; a metric no run wrote gets no panel
    metrics.EVAL_SCORE: "mean return of the best 3 of 5 episodes",
    metrics.SUCCESS_RATE: "success rate on the validation scenes",
}
BOUNDS = {metrics.SUCCESS_RATE: (0.0, 1.0)}  # metrics whose band cannot leave a range


class CurvesError(InputError):
    """No usable run directory; one line."""


@dataclass(frozen=True)
class Curve:
    label: str
    metric: str
    runs: list[str]
    updates: list[int]
    mean: list[float]
    low: list[float]
    high: list[float]
    seeds_at: list[int]  # how many runs reached each point
    budget_updates: int
    wall_time_s: float


def group_label(run_dir: Path) -> str:
    cfg = read_config(run_dir)
    if cfg is None:
        raise CurvesError(f"{run_dir}: no config.yaml (not a run directory)")
    safe = cfg.env.kwargs.get("safety_reward", True)
    label = "DSAC with safety evaluation" if safe else "DSAC without safety evaluation"
    share = cfg.env.kwargs.get("exploring_starts", 0.0)
    return f"{label}, exploring starts {share:g}" if share else label


def band(
    values: list[float], bounds: tuple[float, float] = (-math.inf, math.inf)
) -> tuple[float, float, float]:
    """Mean and 95% t-interval, within `bounds`; a single value has no width."""
    mean = statistics.fmean(values)
    if len(values) < 2:
        return mean, mean, mean
    half = scipy_stats.t.ppf(0.975, len(values) - 1) * statistics.stdev(values)
    half /= math.sqrt(len(values))
    return mean, max(mean - half, bounds[0]), min(mean + half, bounds[1])


def run_series(run: Path, metric: str, until: int | None = None) -> dict[int, float]:
    """A run's evaluations by interval point, those after `until` updates left out."""
    cfg = read_config(run)
    assert cfg is not None  # group_label has read it
    try:
        series = eval_series(read_rows(run), metric, cfg.eval.interval_updates)
    except SummaryError as exc:
        raise CurvesError(str(exc)) from None
    return {u: v for u, v in series.items() if until is None or u <= until}


def build_curve(
    label: str, run_dirs: list[Path], metric: str = metrics.EVAL_SCORE, until: int | None = None
) -> Curve:
    per_run = [run_series(run, metric, until) for run in run_dirs]
    points = sorted({u for scores in per_run for u in scores})
    values = [[scores[u] for scores in per_run if u in scores] for u in points]
    bounds = BOUNDS.get(metric, (-math.inf, math.inf))
    bands = [band(v, bounds) for v in values]
    summaries = [summarize(r) for r in run_dirs]
    walls = [s.wall_time_s for s in summaries if s.wall_time_s]
    budget = max(s.budget_updates or s.updates for s in summaries)
    return Curve(
        label=label,
        metric=metric,
        runs=[str(r) for r in run_dirs],
        updates=points,
        mean=[b[0] for b in bands],
        low=[b[1] for b in bands],
        high=[b[2] for b in bands],
        seeds_at=[len(v) for v in values],
        budget_updates=min(budget, until) if until else budget,
        wall_time_s=statistics.fmean(walls) if walls else math.nan,
    )


def build_curves(run_dirs: list[Path], until: int | None = None) -> list[Curve]:
    """One curve per group and metric; `until`: compare runs over their first that many
    updates (runs trained for different budgets)."""
    if not run_dirs:
        raise CurvesError("no run directories given")
    groups: dict[str, list[Path]] = {}
    for run in run_dirs:
        groups.setdefault(group_label(run), []).append(run)
    curves = [
        build_curve(label, runs, metric, until)
        for metric in METRICS
        for label, runs in sorted(groups.items())
    ]
    return [c for c in curves if c.updates or c.metric == metrics.EVAL_SCORE]


def plot_curves(curves: list[Curve], out: Path, note: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = [m for m in METRICS if any(c.metric == m for c in curves)]
    fig, axes = plt.subplots(1, len(drawn), figsize=(7.5 * len(drawn), 4.5), squeeze=False)
    for ax, metric in zip(axes[0], drawn, strict=True):
        for c in (c for c in curves if c.metric == metric):
            label = f"{c.label} ({len(c.runs)})"
            (line,) = ax.plot(c.updates, c.mean, marker="o", ms=3, label=label)
            ax.fill_between(c.updates, c.low, c.high, color=line.get_color(), alpha=0.2, lw=0)
        ax.set(xlabel="iterations (updates)", ylabel=METRICS[metric])
        ax.grid(alpha=0.3)
        ax.legend(loc="best", title="variant (seeds)")
    fig.suptitle("Training curves: mean over seeds, 95% confidence band")
    fig.text(0.01, 0.01, note, fontsize=8, color="dimgrey")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def default_note(curves: list[Curve], machine: str | None) -> str:
    budget = max(c.budget_updates for c in curves)
    walls = [c.wall_time_s for c in curves if not math.isnan(c.wall_time_s)]
    wall = f", about {statistics.fmean(walls) / 60:.0f} min per run" if walls else ""
    where = f" on {machine}" if machine else ""
    return f"budget: {budget:,} updates per run (the paper: 1,000,000){wall}{where}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", type=Path, nargs="+", help="run directories (one per seed)")
    parser.add_argument("--out", type=Path, default=Path("curves/training-curves.png"))
    parser.add_argument("--note", help="text under the figure (default: the budget run)")
    parser.add_argument("--machine", help="where the runs trained, for the default note")
    parser.add_argument(
        "--until", type=int, metavar="UPDATES", help="only the evaluations up to UPDATES updates"
    )


def run(args: argparse.Namespace) -> int:
    if args.until is not None and args.until <= 0:
        print(
            f"pabal curves: error: --until must be > 0 updates, got {args.until}", file=sys.stderr
        )
        return 2
    try:
        curves = build_curves(args.runs, args.until)
    except CurvesError as exc:
        print(f"pabal curves: error: {exc}", file=sys.stderr)
        return 2
    note = args.note or default_note(curves, args.machine)
    png = plot_curves(curves, args.out, note)
    data = args.out.with_suffix(".json")
    data.write_text(json.dumps({"note": note, "curves": [asdict(c) for c in curves]}, indent=2))
    for c in curves:
        last = f"{c.mean[-1]:.2f} [{c.low[-1]:.2f}, {c.high[-1]:.2f}]" if c.mean else "none"
        print(f"{c.label}, {c.metric}: {len(c.runs)} runs, last evaluation {last}")
    print(f"wrote {png} and {data}")
    return 0
