"""Which of a node's processes are hung: alive by the OS, silent on the network.

A process heartbeats from its main loop (`pabal.runtime.telemetry`), so a process that is
stopped, deadlocked or stuck in a simulator call goes silent while `poll()` still says it runs.
The launcher kills such a process and the supervisor restarts it like a crashed one.

Silence is only held against a process while the launcher hears the rest of the run: when no
heartbeat at all arrives (the router restarting, the link down), every clock starts again once
they come back, so a network fault never looks like a node full of hung processes.
"""

from __future__ import annotations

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
        this_life = beat is not None and beat.pid == pid
        starting = not this_life or beat.state == "starting"
        since = max(beat.at if this_life else started_at, started_at, self._link_back_at)
        limit = self.startup_timeout_s if starting else self.timeout_s
        silent = now - since
        return silent if silent > limit else None
