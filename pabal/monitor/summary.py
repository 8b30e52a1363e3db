"""`pabal-monitor runs/<name>`: what a finished or stopped run did, and its training curves.

Reads only the run directory (config.yaml, metrics.csv, events.jsonl, checkpoints/latest.json),
so it works the same for single-process and cluster runs, on any machine that has a copy.
"""

from __future__ import annotations

import csv
import io
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

from pabal import metrics
from pabal.checkpoint import read_index
from pabal.config import TrainConfig, load_config
from pabal.inputs import InputError, read_text
from pabal.messages import EvalMessage
from pabal.monitor.state import SUPERSEDED, jsonable
from pabal.monitor.view import duration, si
from pabal.rundir import SESSION_ENDS, SESSION_STARTS, Event, RunDir

COLUMNS = ["time", "env_steps", "updates", "name", "value"]
RUN_FILES = ("metrics.csv", "events.jsonl", "config.yaml")
RECENT_EPISODES = 20
LOSS_KEYS = (metrics.CRITIC_LOSS, metrics.POLICY_LOSS)


class SummaryError(InputError):
    """The run directory cannot be read; one printable line."""


@dataclass(frozen=True)
class Row:
    time: float
    env_steps: int
    updates: int
    name: str
    value: float


@dataclass(frozen=True)
class EvalPoint:
    updates: int
    env_steps: int
    score: float
    return_mean: float | None


@dataclass(frozen=True)
class RunSummary:
    """Everything `pabal-monitor runs/<name>` prints (and `--json` emits)."""

    name: str
    path: str
    mode: str | None
    env: str | None
    topology: dict[str, int]
    status: str
    budget_updates: int | None
    budget_env_steps: int | None
    updates: int
    env_steps: int
    episodes: int
    sessions: int
    wall_time_s: float | None
    env_steps_per_s: float | None
    updates_per_s: float | None
    evaluations: int
    final_eval: EvalPoint | None
    best_eval: EvalPoint | None
    final_outcomes: dict[str, float]
    # validation success threshold -> the first evaluation reaching it: {"updates", "time_s"}
    success_reached: dict[str, dict[str, float]]
    recent_return: float | None
    verdict: str | None  # against eval.target_success; None without a target or outcomes
    restarts: dict[str, int]
    exits: dict[str, int]
    hung: dict[str, int]  # of the exits: killed by the launcher after going silent
    drops: dict[str, float]
    checkpoint: int | None
    plots: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return jsonable(asdict(self))


# ------------------------------------------------------------------------ reading
def is_run_dir(path: Path) -> bool:
    try:
        return path.is_dir() and any((path / name).exists() for name in RUN_FILES)
    except OSError as exc:  # a directory that may not be searched
        raise SummaryError(f"{path}: cannot read ({exc.strerror})") from None


def read_rows(run_dir: Path) -> list[Row]:
    """metrics.csv as rows; wall time made monotonic across resumed sessions."""
    path = run_dir / "metrics.csv"
    if not path.exists():
        return []
    try:
        reader = csv.reader(io.StringIO(read_text(path), newline=""))
        head = next(reader, None)
        if head is not None and head != COLUMNS:
            raise SummaryError(f"{path}: expected columns {','.join(COLUMNS)}")
        return _monotonic([row for row in map(_parse_row, reader) if row is not None])
    except InputError as exc:
        raise SummaryError(str(exc)) from None
    except csv.Error as exc:  # e.g. a NUL byte
        raise SummaryError(f"{path}: not CSV ({exc})") from None


def _monotonic(rows: list[Row]) -> list[Row]:
    """The rows with wall time made monotonic: a resumed run restarts its clock."""
    out: list[Row] = []
    offset = last = 0.0
    for row in rows:
        if row.time + offset < last:
            offset = last
        last = row.time + offset
        out.append(Row(last, row.env_steps, row.updates, row.name, row.value))
    return out


def _parse_row(raw: list[str]) -> Row | None:
    """None for a line that is not a full row (a run killed mid-write leaves a partial one)."""
    try:
        t, steps, updates, name, value = raw
        return Row(float(t), int(steps), int(updates), name, float(value))
    except ValueError:
        return None


def read_config(run_dir: Path) -> TrainConfig | None:
    path = run_dir / "config.yaml"
    return load_config(path) if path.exists() else None


def latest_checkpoint(run_dir: Path) -> int | None:
    """The newest checkpoint the index lists (None: no index, or a damaged one)."""
    listed, _ = read_index(run_dir / "checkpoints")
    return max((e.updates for e in listed), default=None)


def eval_points(rows: Sequence[Row]) -> list[EvalPoint]:
    """eval/score rows, each with the eval/return_mean written beside it."""
    means = {(r.updates, r.env_steps): r.value for r in rows if r.name == metrics.EVAL_RETURN_MEAN}
    return [
        EvalPoint(r.updates, r.env_steps, r.value, means.get((r.updates, r.env_steps)))
        for r in rows
        if r.name == metrics.EVAL_SCORE
    ]


def eval_series(rows: Sequence[Row], metric: str, interval: int) -> dict[int, float]:
    """`metric` per evaluation point: a cluster's evaluator scores the first version past each
    multiple of `interval` (1,000 and 1,002 are one point), so updates are floored to it."""
    return {r.updates // interval * interval: r.value for r in rows if r.name == metric}


def eval_history(run_dir: Path) -> list[EvalMessage]:
    """Earlier evaluations of a run, for the live view's trend before new ones arrive."""
    try:
        rows = read_rows(run_dir)
    except SummaryError:
        return []
    return [EvalMessage(version=p.updates, returns=(), score=p.score) for p in eval_points(rows)]


# ------------------------------------------------------------------------ summarizing
def split_sessions(events: Sequence[Event]) -> list[list[Event]]:
    """events.jsonl cut where a launch (or resume) starts."""
    sessions: list[list[Event]] = []
    for event in events:
        if event.kind in SESSION_STARTS or not sessions:
            sessions.append([])
        sessions[-1].append(event)
    return sessions


def session_status(session: Sequence[Event]) -> str:
    kinds = {e.kind for e in session}
    if "cannot_run" in kinds:
        return "failed"
    if not kinds & SESSION_ENDS:
        return "unfinished (still running, or killed before it could stop)"
    if "interrupted" in kinds:
        return "interrupted"
    if "budget_reached" in kinds or session[0].kind == "start":
        return "finished"
    return "stopped before the budget"


def restart_counts(
    events: Sequence[Event],
) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
    """Per process: restarts (the supervisor's count, summed over sessions), exits, and the
    exits that were kills of a hung process."""
    counts: dict[str, Counter[str]] = {k: Counter() for k in ("restarted", "exited", "hung")}
    for event in events:
        if event.kind in counts:
            counts[event.kind][event.fields["process"]] += 1
    return dict(counts["restarted"]), dict(counts["exited"]), dict(counts["hung"])


def last_values(rows: Sequence[Row], wanted: Callable[[str], bool]) -> dict[str, float]:
    """The newest value of every metric whose name `wanted` accepts."""
    out: dict[str, float] = {}
    for r in rows:
        if wanted(r.name):
            out[r.name] = r.value
    return out


def final_outcome_rates(rows: Sequence[Row], final: EvalPoint | None) -> dict[str, float]:
    """The outcome rates of the final evaluation alone: an outcome that did not occur in it has
    no row there, and an older evaluation's value for it would be stale."""
    if final is None:
        return {}
    at = (final.updates, final.env_steps)
    return {
        outcome: r.value
        for r in rows
        if (outcome := metrics.rate_outcome(r.name)) and (r.updates, r.env_steps) == at
    }


def _is_loss(name: str) -> bool:
    kind, _, channel = name.partition("/")
    if kind == "gaps":
        return channel not in SUPERSEDED
    return kind in ("dropped", "rejected", "send_failed") or name == metrics.STALE_DROPPED


def summarize(run_dir: Path) -> RunSummary:
    """The summary of `run_dir` (no plots; see `write_plots`)."""
    cfg = read_config(run_dir)
    rows = read_rows(run_dir)
    events = RunDir.read_events(run_dir)
    sessions = split_sessions(events)
    evals = eval_points(rows)
    returns = [r.value for r in rows if r.name == metrics.EPISODE_RETURN]
    restarts, exits, hung = restart_counts(events)
    updates, env_steps = _progress(rows, events, latest_checkpoint(run_dir))
    wall = sum(s[-1].time - s[0].time for s in sessions) if sessions else None
    if wall is None and rows:
        wall = rows[-1].time
    final_rates = final_outcome_rates(rows, evals[-1] if evals else None)
    return RunSummary(
        name=run_dir.name if cfg is None else cfg.run.name,
        path=str(run_dir),
        mode=None if cfg is None else cfg.mode,
        env=None if cfg is None else cfg.env.id,
        topology={} if cfg is None else cfg.topology.model_dump(),
        status=session_status(sessions[-1]) if sessions else "no events.jsonl",
        budget_updates=None if cfg is None else cfg.budget.updates,
        budget_env_steps=None if cfg is None else cfg.budget.env_steps,
        updates=updates,
        env_steps=env_steps,
        episodes=len(returns),
        sessions=len(sessions),
        wall_time_s=wall,
        env_steps_per_s=env_steps / wall if wall else None,
        updates_per_s=updates / wall if wall else None,
        evaluations=len(evals),
        final_eval=evals[-1] if evals else None,
        best_eval=max(evals, key=lambda p: p.score) if evals else None,
        final_outcomes=final_rates,
        success_reached=success_milestones(rows),
        verdict=verdict(rows, None if cfg is None else cfg.eval.target_success),
        recent_return=(
            sum(returns[-RECENT_EPISODES:]) / len(returns[-RECENT_EPISODES:]) if returns else None
        ),
        restarts=restarts,
        exits=exits,
        hung=hung,
        drops=last_values(rows, _is_loss),
        checkpoint=latest_checkpoint(run_dir),
    )


SUCCESS_MILESTONES = (0.9, 0.95)


def success_milestones(rows: Sequence[Row]) -> dict[str, dict[str, float]]:
    """Time to quality: the first evaluation whose success rate reached each milestone (the
    `time` column: seconds since the run's first start)."""
    evals = [r for r in rows if r.name == metrics.SUCCESS_RATE]
    out = {}
    for goal in SUCCESS_MILESTONES:
        first = next((r for r in evals if r.value >= goal), None)
        if first is not None:
            out[f"{goal:.0%}"] = {"updates": first.updates, "time_s": first.time}
    return out


TREND_POINTS = 3  # the last evaluations a trend is read from
TREND_PP = 5.0  # percentage points between the first and last of them that make a trend


def verdict(rows: Sequence[Row], target: float | None) -> str | None:
    """Where the run stands against the target validation success rate, in one line."""
    evals = [r for r in rows if r.name == metrics.SUCCESS_RATE]
    if target is None or not evals:
        return None
    first = next((r for r in evals if r.value >= target), None)
    final = f"final {100 * evals[-1].value:.0f}% at updates {evals[-1].updates:,}"
    if first is not None:
        when = f"updates {first.updates:,} ({duration(first.time)})"
        return f"target {target:.0%} reached at {when}; {final}"
    best = max(evals, key=lambda r: r.value)
    last = [100 * r.value for r in evals[-TREND_POINTS:]]
    change = last[-1] - last[0]
    trend = "rising" if change >= TREND_PP else "falling" if change <= -TREND_PP else "flat"
    return (
        f"target {target:.0%} not reached: best {100 * best.value:.0f}% at updates "
        f"{best.updates:,}; last {len(last)}: {', '.join(f'{v:.0f}%' for v in last)} ({trend})"
    )


def _progress(rows: Sequence[Row], events: Sequence[Event], ckpt: int | None) -> tuple[int, int]:
    """Updates and env steps reached: the most any source (metrics, events, checkpoint) shows."""
    updates = max([r.updates for r in rows] + [ckpt or 0])
    steps = max([r.env_steps for r in rows] + [0])
    for event in events:
        if event.kind in ("stop", "budget_reached"):
            updates = max(updates, int(event.fields["updates"]))
            steps = max(steps, int(event.fields.get("env_steps", 0)))
    return updates, steps


# ------------------------------------------------------------------------ printing
def _budget(s: RunSummary) -> str:
    parts = []
    if s.budget_updates is not None:
        parts.append(f"updates {s.budget_updates:,}")
    if s.budget_env_steps is not None:
        parts.append(f"env steps {s.budget_env_steps:,}")
    return ", ".join(parts) or "-"


def _done(s: RunSummary) -> str:
    def share(value: int, budget: int | None) -> str:
        return f" ({100 * value / budget:.0f}%)" if budget else ""

    return (
        f"updates {s.updates:,}{share(s.updates, s.budget_updates)}, env steps "
        f"{s.env_steps:,}{share(s.env_steps, s.budget_env_steps)}, {s.episodes:,} episodes"
    )


def eval_line(s: RunSummary) -> str:
    """The final evaluation and the best, or that none ran: the summary's and a stopping run's
    last line say it alike."""
    p, best = s.final_eval, s.best_eval
    if p is None or best is None:
        return "no evaluation ran"
    mean = f", mean {p.return_mean:.2f}" if p.return_mean is not None else ""
    rates = "".join(f", {name} {100 * v:.0f}%" for name, v in s.final_outcomes.items())
    return (
        f"final eval score {p.score:.2f}{mean}{rates} at updates {p.updates:,} "
        f"({s.evaluations} in all; best {best.score:.2f} at {best.updates:,})"
    )


def _quality(s: RunSummary) -> str:
    parts = [
        f"{goal} success at updates {int(p['updates']):,} ({duration(p['time_s'])})"
        for goal, p in s.success_reached.items()
    ]
    missing = [f"{g:.0%}" for g in SUCCESS_MILESTONES if f"{g:.0%}" not in s.success_reached]
    if missing:
        parts.append(f"{' and '.join(missing)} not reached")
    return "; ".join(parts)


def _restarts(s: RunSummary) -> str:
    if not s.restarts and not s.exits:
        return "none"
    names = sorted(set(s.restarts) | set(s.exits))
    return ", ".join(
        f"{n} exited {s.exits.get(n, 0)}x{_hung(s.hung.get(n, 0))}, "
        f"restarted {s.restarts.get(n, 0)}x"
        for n in names
    )


def _hung(count: int) -> str:
    return f" ({count} hung)" if count else ""


def _drops(s: RunSummary) -> str:
    if not s.drops:
        return "none recorded"
    return ", ".join(f"{name} {value:,.0f}" for name, value in s.drops.items())


def render_summary(s: RunSummary) -> Table:
    grid = Table.grid(padding=(0, 2))
    grid.add_column(style="bold", no_wrap=True)
    grid.add_column(overflow="fold")
    kind = ", ".join(x for x in (s.mode, s.env) if x)
    topo = ", ".join(f"{role} {n}" for role, n in s.topology.items())
    status_style = "green" if s.status == "finished" else "yellow"
    rows: list[tuple[str, str | Text]] = [
        ("run", f"{s.name} ({kind})" if kind else s.name),
        ("directory", s.path),
        ("status", Text(s.status, style=status_style)),
        ("budget", _budget(s)),
        ("reached", _done(s)),
        (
            "wall time",
            f"{duration(s.wall_time_s)} in {s.sessions} session(s), "
            f"{si(s.env_steps_per_s)} env steps/s, {si(s.updates_per_s)} updates/s",
        ),
        ("evaluations", eval_line(s)),
        *([("time to quality", _quality(s))] if s.final_outcomes else []),  # success rates
        *([("verdict", s.verdict)] if s.verdict else []),
        (
            "training",
            "-"
            if s.recent_return is None
            else f"return {s.recent_return:.2f} "
            f"(mean of the last {min(s.episodes, RECENT_EPISODES)} episodes)",
        ),
        ("restarts", _restarts(s)),
        ("drops", _drops(s)),
        ("checkpoint", "none" if s.checkpoint is None else f"updates {s.checkpoint:,}"),
    ]
    if s.mode == "cluster" and topo:
        rows.insert(1, ("topology", topo))
    if s.plots:
        rows.append(("plots", ", ".join(s.plots)))
    for label, value in rows:
        grid.add_row(label, value)
    return grid


def print_summary(s: RunSummary, console: Console) -> None:
    console.print(render_summary(s))


# ------------------------------------------------------------------------ plots
def write_plots(run_dir: Path, rows: Sequence[Row] | None = None) -> list[Path]:
    """Training curves as PNGs in `run_dir/plots/`; a plot without data is not written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_rows(run_dir) if rows is None else rows
    cfg = read_config(run_dir)
    target = None if cfg is None else cfg.eval.target_success
    out = run_dir / "plots"
    try:
        out.mkdir(exist_ok=True)
    except OSError as exc:
        raise SummaryError(f"{out}: cannot write the plots there ({exc.strerror})") from None
    written = []
    for name, draw in PLOTS:
        fig = _plot_outcomes(plt, rows, target) if name == OUTCOMES_PLOT else draw(plt, rows)
        if fig is None:
            continue
        path = out / f"{name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _by_name(rows: Sequence[Row], name: str) -> list[Row]:
    return [r for r in rows if r.name == name]


def _running_mean(values: Sequence[float], n: int) -> list[float]:
    out, total = [], 0.0
    for i, v in enumerate(values):
        total += v - (values[i - n] if i >= n else 0.0)
        out.append(total / min(i + 1, n))
    return out


def _plot_eval(plt: Any, rows: Sequence[Row]) -> Any:
    evals = eval_points(rows)
    episodes = _by_name(rows, metrics.EPISODE_RETURN)
    if not evals and not episodes:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    if episodes:
        smooth = _running_mean([r.value for r in episodes], RECENT_EPISODES)
        ax.plot(
            [r.env_steps for r in episodes],
            smooth,
            color="grey",
            lw=1,
            alpha=0.7,
            label=f"training (mean of {RECENT_EPISODES} episodes)",
        )
    if evals:
        xs = [p.env_steps for p in evals]
        ax.plot(xs, [p.score for p in evals], marker="o", ms=3, label="evaluation score")
        means = [(p.env_steps, p.return_mean) for p in evals if p.return_mean is not None]
        if means:
            ax.plot(*zip(*means, strict=True), marker=".", ms=3, lw=1, label="evaluation mean")
    ax.set(xlabel="env steps", ylabel="return", title="Return")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


def _plot_outcomes(plt: Any, rows: Sequence[Row], target: float | None = None) -> Any:
    """The evaluation's outcome rates against updates and against wall clock, with the target
    success rate when one is set."""
    names = sorted({r.name for r in rows if metrics.rate_outcome(r.name)})
    if not names:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, (xlabel, x) in zip(
        axes,
        (("updates", lambda r: r.updates), ("wall clock (min)", lambda r: r.time / 60)),
        strict=True,
    ):
        for name in names:
            points = _by_name(rows, name)
            ax.plot([x(r) for r in points], [100 * r.value for r in points], marker="o", ms=3,
                    label=metrics.rate_outcome(name))  # fmt: skip
        if target is not None:
            ax.axhline(100 * target, color="grey", linestyle=":", linewidth=1, label="target")
        ax.set(xlabel=xlabel, ylim=(-2, 102))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("% of evaluation episodes")
    axes[1].legend()
    fig.suptitle("Evaluation outcomes on the validation scenes")
    fig.tight_layout()
    return fig


def _plot_panels(plt: Any, rows: Sequence[Row], names: Sequence[str], title: str) -> Any:
    present = [n for n in names if any(r.name == n for r in rows)]
    if not present:
        return None
    fig, axes = plt.subplots(
        len(present), 1, figsize=(7, 2.4 * len(present) + 0.6), sharex=True, squeeze=False
    )
    for ax, name in zip(axes[:, 0], present, strict=True):
        points = _by_name(rows, name)
        ax.plot([r.updates for r in points], [r.value for r in points], lw=1)
        ax.set_ylabel(name.split("/", 1)[1])
        ax.grid(alpha=0.3)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("updates")
    return fig


def throughput(rows: Sequence[Row], bins: int = 60) -> list[tuple[float, float, float]]:
    """(wall time, env steps/s, updates/s) from how fast the counters in metrics.csv grew."""
    if len(rows) < 2 or rows[-1].time <= rows[0].time:
        return []
    t0, span = rows[0].time, rows[-1].time - rows[0].time
    edges: dict[int, Row] = {}
    for r in rows:
        edges[min(int((r.time - t0) / span * bins), bins - 1)] = r  # the last row in each bin
    points, prev = [], rows[0]
    for b in sorted(edges):
        r = edges[b]
        dt = r.time - prev.time
        if dt > 0:
            points.append(
                (
                    r.time,
                    max(r.env_steps - prev.env_steps, 0) / dt,
                    max(r.updates - prev.updates, 0) / dt,
                )
            )
        prev = r
    return points


def _plot_throughput(plt: Any, rows: Sequence[Row]) -> Any:
    points = throughput(rows)
    if not points:
        return None
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ts = [p[0] for p in points]
    for ax, column, label in ((axes[0], 1, "env steps/s"), (axes[1], 2, "updates/s")):
        ax.plot(ts, [p[column] for p in points], lw=1)
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].set_title("Throughput")
    axes[1].set_xlabel("wall time (s)")
    return fig


OUTCOMES_PLOT = "success_rate"  # drawn with the run's target success rate
PLOTS = (
    ("eval_return", _plot_eval),
    (OUTCOMES_PLOT, _plot_outcomes),
    ("losses", lambda plt, rows: _plot_panels(plt, rows, LOSS_KEYS, "Losses")),
    (
        "alpha",
        lambda plt, rows: _plot_panels(
            plt, rows, (metrics.ALPHA, metrics.ENTROPY), "Temperature α and policy entropy"
        ),
    ),
    ("throughput", _plot_throughput),
)
