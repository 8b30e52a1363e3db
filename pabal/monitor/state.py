"""What the monitor knows about a run, built from heartbeats, evaluations and episodes.

Free of Zenoh and of the clock: every call takes the time (`time.monotonic()` in the live
view, plain numbers in tests), so alive/late/dead transitions, rates and lags are testable
without a cluster. `Tracker` accumulates messages; `Tracker.snapshot` returns frozen views.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

from pabal import metrics
from pabal.config import ROLES, ClusterConfig, TrainConfig, buffer_min_fill, placement
from pabal.messages import EpisodeMessage, EvalMessage, Heartbeat
from pabal.runtime.liveness import Progress, Stall
from pabal.runtime.telemetry import HEARTBEAT_INTERVAL_S
from pabal.transport.channels import KEEP_LAST

# Two and a half missed heartbeats: late. `cluster.heartbeat_timeout_s` without one: dead.
LATE_AFTER_S = 2.5 * HEARTBEAT_INTERVAL_S
# Rates are averaged over the heartbeats of the last few seconds, so one late beat is no spike.
RATE_WINDOW_S = 5.0
EVAL_HISTORY = 64
EPISODE_WINDOW = 20
# The counter each role is judged by, for the one-number rate column (evaluations are too
# rare for a rate).
PRIMARY = {"actor": "env_steps", "learner": "updates", "owner": "updates", "buffer": "inserted"}
RATED = (
    "env_steps",
    "episodes",
    "updates",
    "inserted",
    "sampled",
    "refused",
    "starved",
    "paused",
    "stale_dropped",
    "evaluations",
)
# Counters that start from zero in a restarted process but should add up over its lives.
LIFETIME = ("env_steps", "episodes")
VERSIONED = ("actor", "learner", "evaluator")  # roles that follow the owner's weights
# Superseded messages on keep-last channels (weights) show up as sequence gaps: not losses.
SUPERSEDED = frozenset(channel.value for channel in KEEP_LAST)
LIVE_STATES = ("alive", "late")

Key = tuple[str, int]


@dataclass(frozen=True)
class Thresholds:
    """A process is late after `late_s` without a heartbeat and dead after `dead_s`."""

    late_s: float = LATE_AFTER_S
    dead_s: float = ClusterConfig.model_fields["heartbeat_timeout_s"].default
    # A process says "starting" once before building its roles, and nothing until that is done.
    startup_s: float = ClusterConfig.model_fields["startup_timeout_s"].default
    # How long to wait for a first heartbeat before calling a process missing (default
    # late_s; `--once` with a shorter `--wait` settles when the wait ends).
    grace_s: float | None = None
    # Work that does not advance this long while every process heartbeats is a stall.
    stall_s: float = ClusterConfig.model_fields["stall_timeout_s"].default

    @classmethod
    def from_config(cls, cluster: ClusterConfig) -> Thresholds:
        dead_s = cluster.heartbeat_timeout_s
        late_s = min(LATE_AFTER_S, dead_s / 2)
        return cls(late_s, dead_s, cluster.startup_timeout_s, stall_s=cluster.stall_timeout_s)

    @property
    def first_beat_s(self) -> float:
        return self.late_s if self.grace_s is None else self.grace_s


@dataclass(frozen=True)
class Limits:
    """Config values that turn numbers into warnings (stale learners, filling buffers)."""

    max_staleness: int | None = None
    min_fill: int | None = None  # per buffer
    samples_per_insert: float | None = None

    @classmethod
    def from_config(cls, cfg: TrainConfig) -> Limits:
        per_buffer = buffer_min_fill(cfg)
        # sync learners are a version behind between rounds by design; a missing share shows
        # as the owner's partial_rounds instead
        stale = cfg.owner.max_staleness if cfg.owner.combine == "async" else None
        return cls(stale, per_buffer, cfg.buffer.samples_per_insert)


NO_LIMITS = Limits()


@dataclass(frozen=True)
class Link:
    """How the monitor's own connection stands; filled in by the live source."""

    endpoints: tuple[str, ...] = ()
    connected: bool | None = None  # None: not known (no Zenoh session, as in tests)
    error: str | None = None
    runs_heard: tuple[str, ...] = ()  # other runs' heartbeats on the same router


@dataclass(frozen=True)
class ProcessView:
    """One row: a process that reported, or one the config expects that never did."""

    role: str
    index: int
    # alive, late, dead, starting, stopping, stopped, missing (never reported), waiting
    state: str
    expected: bool
    node: str | None = None
    host: str | None = None
    pid: int | None = None
    reported: str | None = None  # the process's own word: running, stopping, stopped
    age_s: float | None = None  # since its last heartbeat
    uptime_s: float | None = None
    restarts: int = 0
    weight_version: int | None = None
    lag: int | None = None  # versions behind the owner
    buffer_fill: float | None = None  # fraction of capacity
    env_steps: float | None = None  # over every life of this actor
    episodes: float | None = None  # likewise
    queue: int = 0
    dropped: int = 0
    rejected: int = 0
    stale: int = 0
    rates: Mapping[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    counters: Mapping[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.role}:{self.index}"

    @property
    def rate(self) -> float | None:
        return self.rates.get(PRIMARY.get(self.role, ""))


@dataclass(frozen=True)
class Totals:
    """The cluster at a glance."""

    processes: int
    states: Mapping[str, int]
    env_steps: int
    env_steps_rate: float | None
    episodes: int
    updates: int | None
    updates_rate: float | None
    gradients_rate: float | None  # what learners compute, against what the owner applies
    weight_version: int | None
    buffer_fill: int
    buffer_capacity: int
    replay_ratio: float | None  # sampled per inserted transition, now
    restarts: int
    dropped: int
    rejected: int
    stale: int
    queue: int


@dataclass(frozen=True)
class EvalView:
    """The newest evaluation and the trend of scores."""

    version: int
    score: float
    return_mean: float | None
    returns: tuple[float, ...]
    outcomes: Mapping[str, float]
    scores: tuple[float, ...]
    count: int
    age_s: float | None  # None when it came from metrics.csv, before the monitor started


@dataclass(frozen=True)
class EpisodesView:
    """Training episodes the monitor heard, over the last `EPISODE_WINDOW`."""

    count: int
    return_mean: float
    outcomes: Mapping[str, float]


@dataclass(frozen=True)
class Snapshot:
    """Everything one frame of the live view (or one `--once --json`) shows."""

    run: str
    watched_s: float
    processes: tuple[ProcessView, ...]
    totals: Totals
    eval: EvalView | None
    episodes: EpisodesView | None
    last_heard_s: float | None  # since any heartbeat of the run
    thresholds: Thresholds
    link: Link = Link()
    stall: Stall | None = None  # work that stopped while every process heartbeats
    stalled_s: float | None = None  # since it stopped

    @property
    def seen(self) -> bool:
        return any(p.pid is not None for p in self.processes)

    @property
    def healthy(self) -> bool:
        alive = all(p.state == "alive" for p in self.processes)
        return self.seen and alive and self.stall is None

    @property
    def status(self) -> str:
        if not self.seen:
            return "no-cluster"
        return "ok" if self.healthy else "unhealthy"

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["status"] = self.status
        data["message"] = no_cluster_message(self)
        for view, row in zip(self.processes, data["processes"], strict=True):
            row["name"] = view.name
        return jsonable(data)


# ------------------------------------------------------------------------ pure helpers
def classify(age_s: float | None, reported: str | None, watched_s: float, t: Thresholds) -> str:
    """A process's state from the age of its last heartbeat and what that heartbeat said."""
    if age_s is None:
        return "waiting" if watched_s < t.first_beat_s else "missing"
    if reported == "stopped":
        return "stopped"
    if reported == "starting":  # one beat, then silence while it builds its env and model
        return "starting" if age_s <= max(t.dead_s, t.startup_s) else "dead"
    if age_s > t.dead_s:
        return "dead"
    if reported == "stopping":
        return "stopping"
    return "alive" if age_s <= t.late_s else "late"


def counter_rate(first: Heartbeat, last: Heartbeat, name: str) -> float | None:
    """Per second of the process's own uptime, so delivery jitter does not distort it."""
    dt = last.uptime_s - first.uptime_s
    if dt <= 0 or name not in last.counters or name not in first.counters:
        return None
    delta = last.counters[name] - first.counters[name]
    return delta / dt if delta >= 0 else None


def version_lag(
    owner_version: int, owner_at: float, owner_rate: float | None, version: int, at: float
) -> int | None:
    """How many versions `version` (heard at `at`) trails the owner's, extrapolated to `at`.

    Heartbeats arrive up to a second apart; without the extrapolation a fast owner would
    show every follower a second's worth of updates behind.
    """
    if version < 0:
        return None
    expected = owner_version + (owner_rate or 0.0) * (at - owner_at)
    return max(0, round(expected - version))


def transport_losses(counters: Mapping[str, float]) -> tuple[int, int]:
    """(dropped, rejected) from a heartbeat's transport counters and the role's `rejected`."""
    dropped = rejected = 0.0
    for name, value in counters.items():
        kind, _, channel = name.partition("/")
        if not channel:  # a role's own counter, not the transport's
            continue
        if kind in ("dropped", "send_failed") or (kind == "gaps" and channel not in SUPERSEDED):
            dropped += value
        elif kind == "rejected":
            rejected += value
    return int(dropped), int(rejected + counters.get("rejected", 0.0))


def queue_depth(counters: Mapping[str, float]) -> int:
    return int(sum(v for k, v in counters.items() if k.startswith("queue/")))


def jsonable(value: Any) -> Any:
    """Plain JSON: tuples as lists, NaN and infinities as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def no_cluster_message(snap: Snapshot) -> str | None:
    """Why there is nothing to show, in words a user can act on; None once anything reported."""
    if snap.seen:
        return None
    link, run = snap.link, snap.run
    where = ", ".join(link.endpoints) or "the router"
    if link.connected is False:
        detail = f" ({link.error})" if link.error else ""
        return (
            f"No Zenoh router reachable at {where}{detail}. Is pabal-launch running there, "
            "and is the endpoint right (cluster.connect, or --connect)?"
        )
    if snap.watched_s < snap.thresholds.first_beat_s:
        return f"Waiting for heartbeats of run '{run}' from {where} ..."
    heard = ", ".join(link.runs_heard)
    other = (
        f" The router carries run(s) {heard}: pass --run NAME or fix run.name."
        if heard
        else " No other run reports there either: the cluster is not running, or still starting."
    )
    return (
        f"Connected to {where}, but no process of run '{run}' reported in {snap.watched_s:.0f} s."
        + other
    )


def changes(prev: Snapshot | None, cur: Snapshot) -> list[str]:
    """What happened between two snapshots, as event lines (restarts, state changes)."""
    if prev is None:
        return []
    before = {(p.role, p.index): p for p in prev.processes}
    out = []
    for p in cur.processes:
        old = before.get((p.role, p.index))
        if old is None:
            if cur.watched_s > cur.thresholds.first_beat_s and p.pid is not None:
                out.append(f"{p.name} reported for the first time (pid {p.pid})")
            continue
        if old.pid is not None and p.pid is not None and old.pid != p.pid:
            out.append(f"{p.name} restarted: pid {old.pid} -> {p.pid}, restarts {p.restarts}")
        elif old.state != p.state and old.state != "waiting":
            out.append(f"{p.name} {old.state} -> {p.state}")
        elif old.state == "waiting" and p.state == "missing":
            out.append(f"{p.name} has not reported (missing)")
    return out


# ------------------------------------------------------------------------ accumulation
@dataclass
class _Record:
    """One process's recent heartbeats, and the counts of its earlier lives."""

    beats: deque[tuple[float, Heartbeat]] = field(default_factory=deque)
    carried: dict[str, float] = field(default_factory=dict)

    @property
    def last(self) -> Heartbeat:
        return self.beats[-1][1]

    def add(self, hb: Heartbeat, at: float) -> None:
        if self.beats and _restarted(self.last, hb):
            for name in LIFETIME:
                self.carried[name] = self.carried.get(name, 0) + self.last.counters.get(name, 0.0)
            self.beats.clear()
        self.beats.append((at, hb))
        while len(self.beats) > 2 and self.beats[0][0] < at - RATE_WINDOW_S:
            self.beats.popleft()

    def rates(self) -> dict[str, float]:
        """Per counter, from the oldest beat in the window that has it (a `starting` beat
        carries no counters)."""
        last = self.beats[-1][1]
        out = {}
        for name in RATED:
            first = next((hb for _, hb in self.beats if name in hb.counters), None)
            value = None if first is None else counter_rate(first, last, name)
            if value is not None:
                out[name] = value
        return out


def _restarted(old: Heartbeat, new: Heartbeat) -> bool:
    return new.pid != old.pid or new.uptime_s < old.uptime_s or new.restarts > old.restarts


class OwnerClock(NamedTuple):
    """The owner's version, when it was heard, and how fast it grows (for lags)."""

    version: int
    at: float
    rate: float | None


def expected_processes(cfg: TrainConfig) -> dict[Key, str]:
    """(role, index) -> node, for every process the cluster file places."""
    return {proc: node for node, procs in placement(cfg).items() for proc in procs}


class Tracker:
    """Accumulates what arrives; `snapshot(now)` is the state at `now`."""

    def __init__(
        self,
        run: str,
        started: float,
        expected: Mapping[Key, str] | None = None,
        thresholds: Thresholds = Thresholds(),
        limits: Limits = NO_LIMITS,
    ) -> None:
        self.run = run
        self.started = started
        self.expected = dict(expected or {})
        self.thresholds = thresholds
        self.limits = limits
        self._records: dict[Key, _Record] = {}
        self._evals: deque[tuple[float | None, EvalMessage]] = deque(maxlen=EVAL_HISTORY)
        self._episodes: deque[EpisodeMessage] = deque(maxlen=EPISODE_WINDOW)
        self._episode_count = 0
        self._last_heard: float | None = None
        self._progress = Progress(
            thresholds.stall_s, thresholds.dead_s, self.expected, limits.min_fill
        )

    def observe(self, hb: Heartbeat, at: float) -> None:
        self._records.setdefault((hb.role, hb.index), _Record()).add(hb, at)
        self._progress.observe([hb], at)
        self._last_heard = at

    def observe_eval(self, ev: EvalMessage, at: float | None) -> None:
        """`at` None: an evaluation from before the monitor started (read from metrics.csv)."""
        self._evals.append((at, ev))

    def observe_episode(self, ep: EpisodeMessage) -> None:
        """Training episodes that start as the task does; exploring starts say nothing of it."""
        if ep.exploring_start:
            return
        self._episodes.append(ep)
        self._episode_count += 1

    def snapshot(self, now: float, link: Link = Link()) -> Snapshot:
        watched = now - self.started
        owner = self._owner(now)
        keys = sorted(set(self.expected) | set(self._records), key=_order)
        views = tuple(self._view(k, now, watched, owner) for k in keys)
        self._progress.observe([], now)  # processes gone silent since
        stall = self._progress.stall(now)
        return Snapshot(
            run=self.run,
            watched_s=watched,
            processes=views,
            totals=totals(views),
            eval=self._eval_view(now),
            episodes=self._episodes_view(),
            last_heard_s=None if self._last_heard is None else now - self._last_heard,
            thresholds=self.thresholds,
            link=link,
            stall=stall,
            stalled_s=None if stall is None else now - stall.since,
        )

    def _owner(self, now: float) -> OwnerClock | None:
        rec = self._records.get(("owner", 0))
        if rec is None or "weight_version" not in rec.last.counters:
            return None
        at, hb = rec.beats[-1]
        version = int(hb.counters["weight_version"])
        reporting = classify(now - at, hb.state, self.thresholds.late_s, self.thresholds)
        rate = rec.rates().get("updates") if reporting in LIVE_STATES else None
        return OwnerClock(version, at, rate)

    def _view(self, key: Key, now: float, watched: float, owner: OwnerClock | None) -> ProcessView:
        role, index = key
        node = self.expected.get(key)
        rec = self._records.get(key)
        if rec is None:
            state = classify(None, None, watched, self.thresholds)
            return ProcessView(role, index, state, expected=True, node=node)
        at, hb = rec.beats[-1]
        state = classify(now - at, hb.state, watched, self.thresholds)
        c = hb.counters
        version = int(c["weight_version"]) if "weight_version" in c else None
        lag = None
        live = state in LIVE_STATES
        if live and role in VERSIONED and owner is not None and version is not None:
            lag = version_lag(owner.version, owner.at, owner.rate, version, at)
        rates = rec.rates() if state == "alive" else {}  # a late process's rate is stale
        dropped, rejected = transport_losses(c)
        capacity = c.get("buffer_capacity", 0.0)
        carried = rec.carried
        return ProcessView(
            role,
            index,
            state,
            expected=key in self.expected or not self.expected,
            node=node,
            host=hb.host,
            pid=hb.pid,
            reported=hb.state,
            age_s=now - at,
            uptime_s=hb.uptime_s,
            restarts=hb.restarts,
            weight_version=version,
            lag=lag,
            buffer_fill=c["buffer_fill"] / capacity if capacity > 0 else None,
            env_steps=carried.get("env_steps", 0) + c["env_steps"] if "env_steps" in c else None,
            episodes=carried.get("episodes", 0) + c["episodes"] if "episodes" in c else None,
            queue=queue_depth(c),
            dropped=dropped,
            rejected=rejected,
            stale=int(c.get("stale_dropped", 0.0)),
            rates=rates,
            notes=notes(role, c, rates, lag, self.limits),
            counters=dict(c),
        )

    def _eval_view(self, now: float) -> EvalView | None:
        if not self._evals:
            return None
        at, ev = self._evals[-1]
        return EvalView(
            version=ev.version,
            score=ev.score,
            return_mean=sum(ev.returns) / len(ev.returns) if ev.returns else None,
            returns=tuple(ev.returns),
            outcomes=metrics.outcome_rates(ev.outcomes),
            scores=tuple(e.score for _, e in self._evals),
            count=len(self._evals),
            age_s=None if at is None else now - at,
        )

    def _episodes_view(self) -> EpisodesView | None:
        if not self._episodes:
            return None
        returns = [e.episode_return for e in self._episodes]
        return EpisodesView(
            count=self._episode_count,
            return_mean=sum(returns) / len(returns),
            outcomes=metrics.outcome_rates(e.outcome for e in self._episodes),
        )


def _order(key: Key) -> tuple[int, int]:
    role, index = key
    return (ROLES.index(role) if role in ROLES else len(ROLES), index)


def notes(
    role: str,
    c: Mapping[str, float],
    rates: Mapping[str, float],
    lag: int | None,
    limits: Limits,
) -> tuple[str, ...]:
    """Short warnings: where samples pile up, where learners starve, where gradients go stale."""
    out = []
    if c.get("spare", 0.0) > 0:
        return ("spare",)  # a sync learner beyond the round plan's groups: idle by design
    if role in VERSIONED and c.get("weight_version", 0.0) < 0:
        out.append("no weights yet")
    if rates.get("paused", 0.0) > 0:
        out.append("paused by buffers")
    if rates.get("starved", 0.0) > 0:
        out.append("starved")
    stale_after = limits.max_staleness
    if role == "learner" and lag is not None and stale_after is not None and lag > stale_after:
        out.append("stale")
    if role == "buffer":
        if c.get("accepting", 1.0) <= 0:
            out.append("holding inserts")
        if limits.min_fill is not None and c.get("buffer_fill", 0.0) < limits.min_fill:
            out.append("filling")
    if rates.get("stale_dropped", 0.0) > 0:
        out.append("dropping stale")
    return tuple(out)


def totals(views: Sequence[ProcessView]) -> Totals:
    """Sums over processes; rates only over processes that are still reporting."""
    by_role = {r: [v for v in views if v.role == r] for r in {v.role for v in views}}
    actors, buffers = by_role.get("actor", []), by_role.get("buffer", [])
    owner = next(iter(by_role.get("owner", [])), None)
    inserted = _sum_rate(buffers, "inserted")
    sampled = _sum_rate(buffers, "sampled")
    return Totals(
        processes=len(views),
        states=dict(Counter(v.state for v in views)),
        env_steps=int(sum(v.env_steps or 0.0 for v in actors)),
        env_steps_rate=_sum_rate(actors, "env_steps"),
        episodes=int(sum(v.episodes or 0.0 for v in actors)),
        updates=None
        if owner is None or owner.pid is None
        else int(owner.counters.get("updates", 0)),
        updates_rate=None if owner is None else owner.rates.get("updates"),
        gradients_rate=_sum_rate(by_role.get("learner", []), "updates"),
        weight_version=None if owner is None else owner.weight_version,
        buffer_fill=int(sum(v.counters.get("buffer_fill", 0.0) for v in buffers)),
        buffer_capacity=int(sum(v.counters.get("buffer_capacity", 0.0) for v in buffers)),
        replay_ratio=sampled / inserted if inserted and sampled is not None else None,
        restarts=sum(v.restarts for v in views),
        dropped=sum(v.dropped for v in views),
        rejected=sum(v.rejected for v in views),
        stale=sum(v.stale for v in views),
        queue=sum(v.queue for v in views),
    )


def _sum_rate(views: Sequence[ProcessView], name: str) -> float | None:
    values = [v.rates[name] for v in views if name in v.rates]
    return sum(values) if values else None
