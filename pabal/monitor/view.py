"""Rendering a `Snapshot` for a terminal: one table row per process, totals, evaluation.

Layouts are chosen by width: below `WIDE` columns the table keeps what fits in 80 columns
(drops, rejections and stale gradients summed in one column); wider terminals get the
breakdown, uptime, totals per process and notes. Colour comes from rich, which leaves it out
when the output is not a terminal or `NO_COLOR` is set.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from rich import box
from rich.console import Console, Group, JustifyMethod, OverflowMethod, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from pabal.monitor.state import (
    EPISODE_WINDOW,
    NO_LIMITS,
    PRIMARY,
    EvalView,
    Limits,
    ProcessView,
    Snapshot,
    no_cluster_message,
)
from pabal.runtime.liveness import Stall

WIDE = 110
STATE_STYLE = {
    "alive": "green",
    "late": "yellow",
    "dead": "bold red",
    "missing": "red",
    "starting": "cyan",
    "stopping": "cyan",
    "stopped": "cyan",
    "waiting": "dim",
}
BARS = "▁▂▃▄▅▆▇█"
ASCII_BARS = "_.-=+*#@"
TOTALS = {**PRIMARY, "evaluator": "evaluations"}
RATE_LEGEND = "RATE: env steps/s (actor), updates/s (learner, owner), inserts/s (buffer)"


def ascii_only(console: Console) -> bool:
    """Whether bars must be ASCII (a terminal or file that cannot take UTF-8)."""
    return not console.encoding.lower().startswith("utf")


def _cut(ascii_only: bool) -> OverflowMethod:
    """Rich's ellipsis is not ASCII; a console that cannot take it gets a plain cut."""
    return "crop" if ascii_only else "ellipsis"


def si(value: float | None, digits: int = 3) -> str:
    """A short number: 2.7k, 52k, 1.5M, 84.2, 0.96; '-' for unknown."""
    if value is None:
        return "-"
    for factor, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= factor:
            scaled = value / factor
            return f"{scaled:.1f}{suffix}" if abs(scaled) < 10 else f"{scaled:.0f}{suffix}"
    if value == int(value) or abs(value) >= 100:
        return f"{value:.0f}"
    return f"{value:.{digits}g}"


def duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 10:
        return f"{seconds:.1f}s"
    if seconds < 120:
        return f"{seconds:.0f}s"
    minutes = int(seconds // 60)
    if minutes < 120:
        return f"{minutes}m{int(seconds % 60):02d}s"
    return f"{minutes // 60}h{minutes % 60:02d}m"


def sparkline(values: Sequence[float], width: int, ascii_only: bool = False) -> str:
    """The last `width` values as bars scaled between their min and max."""
    bars = ASCII_BARS if ascii_only else BARS
    tail = list(values)[-width:]
    if not tail:
        return ""
    lo, hi = min(tail), max(tail)
    span = hi - lo
    if span <= 0:
        return bars[len(bars) // 2] * len(tail)
    return "".join(bars[min(int((v - lo) / span * len(bars)), len(bars) - 1)] for v in tail)


def _pct(fraction: float | None) -> str:
    return "-" if fraction is None else f"{100 * fraction:.0f}%"


def _count(value: int | None) -> str:
    return "-" if value is None else f"{value:,}" if value < 10_000_000 else si(value)


def _lag(p: ProcessView, limits: Limits) -> Text:
    if p.lag is None:
        return Text("-")
    style = ""
    if p.role == "learner" and limits.max_staleness is not None and p.lag > limits.max_staleness:
        style = "bold red"
    return Text(str(p.lag), style=style)


def _state(p: ProcessView) -> Text:
    return Text(p.state, style=STATE_STYLE.get(p.state, ""))


def _host(p: ProcessView) -> Text:
    if p.host is not None:
        return Text(p.host)
    return Text(p.node or "-", style="dim")


def _rate(p: ProcessView) -> str:
    return "-" if p.rate is None else f"{si(p.rate)}/s"


@dataclass(frozen=True)
class Column:
    header: str
    cell: Callable[[ProcessView, Limits], str | Text]
    justify: JustifyMethod = "right"


def _reported(
    cell: Callable[[ProcessView], str | Text],
) -> Callable[[ProcessView, Limits], str | Text]:
    """A cell that reads a heartbeat: '-' for a process that never reported."""
    return lambda p, _limits: cell(p) if p.pid is not None else Text("-", style="dim")


def _version(p: ProcessView) -> str:
    return "-" if p.weight_version is None or p.weight_version < 0 else str(p.weight_version)


def _total(p: ProcessView) -> str:
    return si(p.env_steps if p.role == "actor" else p.counters.get(TOTALS.get(p.role, "")))


def _losses(p: ProcessView) -> Text:
    n = p.dropped + p.rejected + p.stale
    return Text(_count(n), style="yellow" if n else "")


PROCESS = Column("PROCESS", lambda p, _: p.name, "left")
HOST = Column("HOST", lambda p, _: _host(p), "left")
PID = Column("PID", _reported(lambda p: str(p.pid)))
STATE = Column("STATE", lambda p, _: _state(p), "left")
SEEN = Column("SEEN", _reported(lambda p: duration(p.age_s)))
UPTIME = Column("UPTIME", _reported(lambda p: duration(p.uptime_s)))
RESTARTS = Column("RST", _reported(lambda p: str(p.restarts)))
TOTAL = Column("TOTAL", _reported(_total))
RATE = Column("RATE", lambda p, _: _rate(p))
FILL = Column("FILL", lambda p, _: _pct(p.buffer_fill))
VERSION = Column("VER", lambda p, _: _version(p))
LAG = Column("LAG", _lag)
QUEUE = Column("QUEUE", _reported(lambda p: str(p.queue)))
DROPS = Column("DROPS", _reported(_losses))
DROPPED = Column("DROP", _reported(lambda p: _count(p.dropped)))
REJECTED = Column("REJ", _reported(lambda p: _count(p.rejected)))
STALE = Column("STALE", _reported(lambda p: _count(p.stale)))
NOTES = Column("NOTES", lambda p, _: Text(", ".join(p.notes), style="yellow"), "left")


def hosts(snap: Snapshot) -> list[str]:
    return sorted({p.host for p in snap.processes if p.host is not None})


def columns(width: int, n_hosts: int) -> list[Column]:
    """What fits: 80 columns keep one loss column and drop HOST when all share one host."""
    if width >= WIDE:
        return [
            PROCESS, HOST, PID, STATE, SEEN, UPTIME, RESTARTS, TOTAL, RATE, FILL, VERSION, LAG,
            QUEUE, DROPPED, REJECTED, STALE, NOTES,
        ]  # fmt: skip
    placed = [HOST] if n_hosts > 1 else [SEEN]
    return [PROCESS, *placed, PID, STATE, RESTARTS, RATE, FILL, VERSION, LAG, QUEUE, DROPS]


def process_table(snap: Snapshot, width: int, limits: Limits, ascii_only: bool = False) -> Table:
    """One row per process, including expected ones that never reported."""
    table = Table(
        box=box.SIMPLE_HEAD,
        padding=(0, 1, 0, 0) if width >= WIDE else 0,
        pad_edge=False,
        show_edge=False,
        header_style="bold",
    )
    chosen = columns(width, len(hosts(snap)))
    for col in chosen:
        host = col is HOST
        table.add_column(
            col.header,
            justify=col.justify,
            no_wrap=col is not NOTES,
            overflow=_cut(ascii_only) if host else "fold",
            max_width=(24 if width >= WIDE else 12) if host else None,
        )
    for p in snap.processes:
        table.add_row(*(col.cell(p, limits) for col in chosen))
    return table


def pack(parts: Iterable[str], width: int, gap: str = "   ") -> list[str]:
    """Greedy lines of `parts`, never splitting a part (so a label stays with its value)."""
    lines: list[str] = []
    for part in parts:
        if lines and len(lines[-1]) + len(gap) + len(part) <= width:
            lines[-1] += gap + part
        else:
            lines.append(part)
    return lines


def _per_s(rate: float | None) -> str:
    return "" if rate is None else f" ({si(rate)}/s)"


def totals_lines(snap: Snapshot, width: int, limits: Limits) -> list[str]:
    t = snap.totals
    parts = [
        f"env steps {t.env_steps:,}{_per_s(t.env_steps_rate)}",
        f"updates {_count(t.updates)}{_per_s(t.updates_rate)}",
        f"gradients {si(t.gradients_rate)}/s" if t.gradients_rate is not None else "",
        f"episodes {t.episodes:,}",
    ]
    if t.buffer_capacity:
        fill = t.buffer_fill / t.buffer_capacity
        parts.append(f"replay {t.buffer_fill:,}/{t.buffer_capacity:,} ({_pct(fill)})")
    if t.replay_ratio is not None:
        target = limits.samples_per_insert
        goal = f" (target {si(target)})" if target is not None else ""
        parts.append(f"samples/insert {si(t.replay_ratio)}{goal}")
    parts += [
        f"restarts {t.restarts}",
        f"dropped {t.dropped:,}, rejected {t.rejected:,}, stale gradients {t.stale:,}",
    ]
    return pack([p for p in parts if p], width)


def eval_lines(ev: EvalView | None, snap: Snapshot, width: int, ascii_only: bool) -> list[str]:
    if ev is None:
        return ["evaluation: none yet"]
    when = f"{duration(ev.age_s)} ago" if ev.age_s is not None else "from metrics.csv"
    parts = [f"eval at v{ev.version:,}", f"score {ev.score:.2f}"]
    if ev.return_mean is not None:
        parts.append(f"mean {ev.return_mean:.2f} of {len(ev.returns)}")
    parts += [f"{name} {_pct(rate)}" for name, rate in ev.outcomes.items()]
    parts.append(f"({when})")
    lines = pack(parts, width, gap="  ")
    if len(ev.scores) > 1:
        tail = f"  {len(ev.scores)} evals, best {max(ev.scores):.2f}, first {ev.scores[0]:.2f}"
        room = min(48, width - len("trend ") - len(tail))
        if room >= 8:
            lines.append(f"trend {sparkline(ev.scores, room, ascii_only)}{tail}")
        else:
            lines.append(f"trend {sparkline(ev.scores, max(width - 6, 1), ascii_only)}")
    ep = snap.episodes
    if ep is not None:
        parts = [
            f"training return {ep.return_mean:.2f} (last {min(ep.count, EPISODE_WINDOW)} episodes)"
        ]
        parts += [f"{name} {_pct(rate)}" for name, rate in ep.outcomes.items()]
        lines += pack(parts, width, gap="  ")
    return lines


def header(snap: Snapshot, width: int, ascii_only: bool = False) -> list[Text]:
    """Who is watched where, then how many processes are alive."""
    where = ", ".join(snap.link.endpoints) or "-"
    only = hosts(snap)
    on = f"  host {only[0]}" if len(only) == 1 and width < WIDE else ""
    title = Text("pabal-monitor", style="bold")
    title.append(f"  run {snap.run}  {where}{on}  {time.strftime('%H:%M:%S')}")
    title.truncate(width, overflow=_cut(ascii_only))
    counts = snap.totals.states
    style = "green" if snap.healthy else "bold red" if snap.seen else "yellow"
    status = Text(f"{counts.get('alive', 0)}/{snap.totals.processes} alive", style=style)
    others = [f"{n} {s}" for s, n in counts.items() if s != "alive" and n]
    if others:
        status.append(", " + ", ".join(others), style=style)
    status.append(f"   watching {duration(snap.watched_s)}", style="dim")
    status.truncate(width, overflow=_cut(ascii_only))
    return [title, status]


def stall_line(stall: Stall, stalled_s: float) -> Text:
    """Work that stopped while every process heartbeats, and where to look."""
    return Text(
        f"stalled: {stall.what} stopped advancing {duration(stalled_s)} ago while every "
        f"process heartbeats; likely {stall.where}",
        style="bold red",
    )


def render(
    snap: Snapshot,
    width: int,
    limits: Limits = NO_LIMITS,
    events: Sequence[str] = (),
    ascii_only: bool = False,
) -> RenderableType:
    """The whole frame: a message instead of an empty table when nothing reports."""
    message = no_cluster_message(snap)
    parts: list[RenderableType] = [*header(snap, width, ascii_only)]
    if message is not None:
        parts.append(Panel(Text(message), title="no cluster", border_style="yellow", width=width))
        return Group(*parts)
    if all(p.state == "stopped" for p in snap.processes):
        parts.append(Text("the run has stopped: every process said so", style="cyan"))
    elif snap.link.connected is False:
        parts.append(Text("lost the connection to the router; reconnecting", style="bold red"))
    elif snap.last_heard_s is not None and snap.last_heard_s > snap.thresholds.dead_s:
        parts.append(
            Text(
                f"no heartbeat from any process for {duration(snap.last_heard_s)}: "
                "the run has stopped, or this monitor lost its connection",
                style="bold red",
            )
        )
    if snap.stall is not None and snap.stalled_s is not None:
        parts.append(stall_line(snap.stall, snap.stalled_s))
    parts.append(process_table(snap, width, limits, ascii_only))
    if width < WIDE:
        parts.append(Text(RATE_LEGEND[:width], style="dim"))
    parts += [Text(line) for line in totals_lines(snap, width, limits)]
    parts += [Text(line) for line in eval_lines(snap.eval, snap, width, ascii_only)]
    parts += [Text(e[:width], style="dim") for e in events]
    return Group(*parts)
