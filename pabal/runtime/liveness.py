"""Which of a node's processes are hung, and whether the run as a whole still advances.

A process heartbeats from its main loop (`pabal.runtime.telemetry`), so a process that is
stopped, deadlocked or stuck in a simulator call goes silent while `poll()` still says it runs.
The launcher kills such a process and the supervisor restarts it like a crashed one.

Silence is only held against a process while the launcher hears the rest of the run: when no
heartbeat at all arrives (the router restarting, the link down), every clock starts again once
they come back, so a network fault never looks like a node full of hung processes.

A run can also stall with every process heartbeating: actors sending where no buffer listens,
learners computing on weights the owner will not take. `Progress` follows the counters the
heartbeats carry along the run's pipeline (`STAGES`) and names the first stage that stopped
while the one before it goes on: the likely place.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass

from pabal.messages import Heartbeat
from pabal.runtime.telemetry import HEARTBEAT_INTERVAL_S

# No heartbeat from anyone for this long: the launcher's own link is in doubt, not a process.
LINK_QUIET_S = 3 * HEARTBEAT_INTERVAL_S


@dataclass
class _Beat:
    pid: int
    state: str
    at: float


class Liveness:
    """Last heartbeat per process name ("role:index" of its first role), by pid."""

    def __init__(self, timeout_s: float, startup_timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.startup_timeout_s = startup_timeout_s
        self._beats: dict[str, _Beat] = {}
        self._heard_at: float | None = None
        self._link_back_at = float("-inf")  # when heartbeats resumed after a quiet link

    def observe(self, beats: list[Heartbeat], now: float) -> None:
        for hb in beats:
            self._beats[f"{hb.role}:{hb.index}"] = _Beat(hb.pid, hb.state, now)
        if beats:
            if self._heard_at is None or now - self._heard_at > LINK_QUIET_S:
                self._link_back_at = now
            self._heard_at = now

    def silent_for(self, name: str, pid: int, started_at: float, now: float) -> float | None:
        """Seconds process `name` (this life: `pid`, started at `started_at`) has been silent
        beyond what its state allows, or None while it is within it."""
        if self._heard_at is None or now - self._heard_at > LINK_QUIET_S:
            return None  # nothing heard at all: not this process's fault
        beat = self._beats.get(name)
        this_life = beat if beat is not None and beat.pid == pid else None
        starting = this_life is None or this_life.state == "starting"
        heard = this_life.at if this_life is not None else started_at
        since = max(heard, started_at, self._link_back_at)
        limit = self.startup_timeout_s if starting else self.timeout_s
        silent = now - since
        return silent if silent > limit else None


@dataclass(frozen=True)
class Stage:
    """One step of the run's work, as its role counts it in heartbeats."""

    name: str
    role: str
    counter: str


# Work flows down this list: actors step, buffers take what they send, learners compute on
# their batches, the owner applies the gradients. With a replay ratio a stall anywhere soon
# stops the stages above it too; the first stopped after one that goes on is where to look.
STAGES = (
    Stage("env steps", "actor", "env_steps"),
    Stage("inserts", "buffer", "inserted"),
    Stage("gradients", "learner", "updates"),
    Stage("updates", "owner", "updates"),
)
# Where work stops when a stage is stopped and the one before it goes on.
AFTER = {
    "inserts": "actors step, buffers receive nothing",
    "gradients": "buffers fill, learners compute nothing",
    "updates": "learners compute, the owner applies nothing",
}
# Counters that say why every stage stopped, as far as they advance.
WAITING = (
    Stage("actors wait for buffer credit", "actor", "paused"),
    Stage("learners get no batches", "learner", "starved"),
    Stage("learners wait for weights", "learner", "waiting"),
)
LEARNING = ("gradients", "updates")  # expected only once the buffers hold min_fill


@dataclass(frozen=True)
class Stall:
    """Stages that stopped advancing while every process heartbeats."""

    stopped: tuple[str, ...]
    where: str  # the likely place, in words
    roles: tuple[str, ...]  # the roles on either side of it
    since: float  # when the first of them last advanced (or was first expected to)

    @property
    def what(self) -> str:
        return ", ".join(self.stopped)


@dataclass
class _Seen:
    pid: int
    state: str
    at: float
    counters: Mapping[str, float]


class Progress:
    """When each stage last advanced; a `Stall` once one expected to has not for `timeout_s`.

    A stage is expected to advance only while every process of the run heartbeats as running
    (a process starting, restarting or gone is liveness's to judge), and gradients and updates
    only once every buffer holds its share of `min_fill` (None: once they have advanced). Every
    call takes the time, so the launcher and pabal-monitor share it and tests need no clock.
    """

    def __init__(
        self,
        timeout_s: float,
        heartbeat_timeout_s: float,
        processes: Collection[tuple[str, int]] = (),
        min_fill: int | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.processes = set(processes)  # empty: those heard
        self.min_fill = min_fill
        self._seen: dict[tuple[str, int], _Seen] = {}
        self._advanced: dict[tuple[str, str], float] = {}  # (role, counter) -> when
        self._running_since: float | None = None
        self._filled_since: float | None = None

    def observe(self, beats: list[Heartbeat], now: float) -> None:
        for hb in beats:
            key = (hb.role, hb.index)
            before = self._seen.get(key)
            if before is not None and before.pid == hb.pid:
                for name, value in hb.counters.items():
                    if value > before.counters.get(name, value):
                        self._advanced[(hb.role, name)] = now
            self._seen[key] = _Seen(hb.pid, hb.state, now, hb.counters)
        running = self._all_running(now)
        self._running_since = self._since(self._running_since, running, now)
        self._filled_since = self._since(self._filled_since, running and self._filled(), now)

    @staticmethod
    def _since(since: float | None, holds: bool, now: float) -> float | None:
        if not holds:
            return None
        return now if since is None else since

    def _all_running(self, now: float) -> bool:
        expected = self.processes or set(self._seen)
        return bool(expected) and all(
            (seen := self._seen.get(key)) is not None
            and seen.state == "running"
            and now - seen.at <= self.heartbeat_timeout_s
            for key in expected
        )

    def _filled(self) -> bool:
        if self.min_fill is None:
            return any(self.last_advanced(s) > -math.inf for s in STAGES if s.name in LEARNING)
        buffers = [s for (role, _), s in self._seen.items() if role == "buffer"]
        return bool(buffers) and all(
            s.counters.get("buffer_fill", 0.0)
            >= min(self.min_fill, s.counters.get("buffer_capacity", self.min_fill))
            for s in buffers
        )

    def last_advanced(self, stage: Stage) -> float:
        """When a process of `stage`'s role last reported its counter grown (-inf: never)."""
        return self._advanced.get((stage.role, stage.counter), -math.inf)

    def stall(self, now: float) -> Stall | None:
        """The stages expected to advance that have not for `timeout_s`, if any."""
        if self._running_since is None:
            return None
        stopped: dict[str, float] = {}
        for stage in STAGES:
            expected = self._filled_since if stage.name in LEARNING else self._running_since
            if expected is None:
                continue
            last = max(self.last_advanced(stage), expected)
            if now - last >= self.timeout_s:
                stopped[stage.name] = last
        if not stopped:
            return None
        where, roles = self._place(set(stopped), now)
        return Stall(tuple(stopped), where, roles, min(stopped.values()))

    def _place(self, stopped: set[str], now: float) -> tuple[str, tuple[str, ...]]:
        """The first stopped stage after one that goes on; if the first stopped too, what
        the roles wait for."""
        for before, stage in itertools.pairwise(STAGES):
            if stage.name in stopped and before.name not in stopped:
                return AFTER[stage.name], (before.role, stage.role)
        waiting = [w.name for w in WAITING if now - self.last_advanced(w) < self.timeout_s]
        return "; ".join(waiting) or "nothing advances", tuple(s.role for s in STAGES)

    def resumed(self, stall: Stall) -> bool:
        """Whether every stage `stall` found stopped has advanced since."""
        stages = [s for s in STAGES if s.name in stall.stopped]
        return all(self.last_advanced(s) > stall.since for s in stages)
