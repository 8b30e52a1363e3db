"""The live side: a Zenoh session that only listens, and the loops that draw, print or report.

The monitor declares subscribers and nothing else: no publisher, no heartbeat, no queryable,
so starting or stopping it changes nothing in the run. Zenoh's threads only append payloads
to bounded queues (the transport's subscriptions); decoding happens here, in `poll`.
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import zenoh
from rich.console import Console
from rich.live import Live

from pabal.config import TrainConfig
from pabal.messages import EpisodeMessage, EvalMessage, Heartbeat, Scope
from pabal.monitor.state import Limits, Link, Snapshot, Tracker, changes
from pabal.monitor.view import ascii_only, render
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config, tls_settings

POLL_S = 0.25  # how often queues are drained, so a heartbeat's age is right to a quarter second
RETRY_S = 3.0  # between attempts to reach a router that did not answer
EVENTS_SHOWN = 5


def monitor_tls(cfg: TrainConfig) -> dict[str, Any] | None:
    """The run's mutual-TLS settings, with the monitor's certificate (see `cluster.tls`)."""
    tls = cfg.cluster.tls
    return None if tls is None else tls_settings(tls, "monitor")


class ZenohSource:
    """Heartbeats, evaluations and episodes of one run, drained into a `Tracker`."""

    def __init__(
        self,
        run: str,
        endpoints: Sequence[str],
        tls: dict[str, Any] | None = None,
        connect_timeout_s: float = 2.0,
        scope: Scope | None = None,
    ) -> None:
        self.run = run
        self.scope = scope  # what the run can send, from its config (None: not known)
        self.endpoints = tuple(endpoints)
        self.tls = tls
        self.connect_timeout_s = connect_timeout_s
        self.transport: ZenohTransport | None = None
        self.error: str | None = None
        self._next_try = 0.0
        self._runs: set[str] = set()
        self._subs: dict[Channel, Any] = {}
        self._any_run: Any = None

    def _open(self) -> None:
        conf = session_config(
            "client",
            connect=list(self.endpoints),
            connect_timeout_ms=int(self.connect_timeout_s * 1000),
            tls=self.tls,
        )
        try:
            transport = ZenohTransport(conf, run=self.run, sender="monitor", scope=self.scope)
        except zenoh.ZError as exc:
            self.error = str(exc).split(" at /")[0]
            return
        self.transport, self.error = transport, None
        self._subs = {
            Channel.HEARTBEAT: transport.subscribe_key(
                keys.all_heartbeats(self.run), Channel.HEARTBEAT
            ),
            Channel.EVAL: transport.subscribe(Channel.EVAL),
            Channel.EPISODES: transport.subscribe(Channel.EPISODES),
        }
        # Key expressions only, never decoded: which runs this router carries, for the
        # "wrong run id?" hint.
        self._any_run = transport.session.declare_subscriber(
            f"{keys.ROOT}/*/{Channel.HEARTBEAT.value}/**", self._on_any_run
        )

    def _on_any_run(self, sample: zenoh.Sample) -> None:  # Zenoh's thread: one set insert
        self._runs.add(str(sample.key_expr).split("/")[1])

    def poll(self, tracker: Tracker, now: float) -> None:
        """Connect when due, then hand everything that arrived to the tracker."""
        if self.transport is None and now >= self._next_try:
            self._next_try = now + RETRY_S
            self._open()
        if self.transport is None:
            return
        beats: list[Heartbeat] = self._subs[Channel.HEARTBEAT].drain()
        for hb in beats:
            tracker.observe(hb, now)
        evals: list[EvalMessage] = self._subs[Channel.EVAL].drain()
        for ev in evals:
            tracker.observe_eval(ev, now)
        episodes: list[EpisodeMessage] = self._subs[Channel.EPISODES].drain()
        for ep in episodes:
            tracker.observe_episode(ep)

    def link(self) -> Link:
        connected = False
        if self.transport is not None:
            connected = bool(self.transport.session.info.routers_zid())
        return Link(
            endpoints=self.endpoints,
            connected=connected,
            error=self.error,
            runs_heard=tuple(sorted(self._runs - {self.run})),
        )

    def close(self) -> None:
        if self.transport is None:
            return
        self._any_run.undeclare()
        self.transport.close()
        self.transport = None


def listen(source: ZenohSource, tracker: Tracker, seconds: float) -> Snapshot:
    """Collect for `seconds`, then take one snapshot (what `--once` reports)."""
    start = time.monotonic()
    while True:
        now = time.monotonic()
        source.poll(tracker, now)
        if now - start >= seconds:
            return tracker.snapshot(now, source.link())
        time.sleep(min(POLL_S, max(seconds - (now - start), 0.01)))


def frames(
    source: ZenohSource, tracker: Tracker, interval_s: float, first_after_s: float = 0.0
) -> Iterator[Snapshot]:
    """Snapshots every `interval_s` (the first after `first_after_s`), draining the queues in
    between; runs until interrupted."""
    next_frame = time.monotonic() + first_after_s
    while True:
        now = time.monotonic()
        source.poll(tracker, now)
        if now >= next_frame:
            next_frame = now + interval_s
            yield tracker.snapshot(now, source.link())
        time.sleep(POLL_S)


class EventLog:
    """The last few changes between frames, stamped with the wall clock."""

    def __init__(self, size: int = EVENTS_SHOWN) -> None:
        self.lines: deque[str] = deque(maxlen=size)
        self._prev: Snapshot | None = None

    def update(self, snap: Snapshot) -> list[str]:
        stamp = time.strftime("%H:%M:%S")
        new = [f"{stamp} {line}" for line in changes(self._prev, snap)]
        self.lines.extend(new)
        self._prev = snap
        return new


def watch_live(
    source: ZenohSource,
    tracker: Tracker,
    console: Console,
    interval_s: float,
    limits: Limits,
) -> None:
    """Redraw in place on a terminal, like top."""
    events = EventLog()
    bars = ascii_only(console)
    with Live(console=console, auto_refresh=False, transient=False) as live:
        for snap in frames(source, tracker, interval_s):
            events.update(snap)
            frame = render(snap, console.width, limits, list(events.lines), bars)
            live.update(frame, refresh=True)


def watch_plain(
    source: ZenohSource,
    tracker: Tracker,
    console: Console,
    interval_s: float,
    limits: Limits,
) -> None:
    """Not a terminal (a pipe, a log file): print a full frame every `interval_s`."""
    events = EventLog()
    # No "waiting" frame on a log: the first one comes once processes had time to report.
    first = min(interval_s, tracker.thresholds.first_beat_s)
    for snap in frames(source, tracker, interval_s, first):
        new = events.update(snap)
        console.print(render(snap, console.width, limits, new, ascii_only(console)))
        console.print()


def watch_json(
    source: ZenohSource, tracker: Tracker, interval_s: float, emit: Callable[[str], None]
) -> None:
    """One JSON object per line every `interval_s` (JSON Lines), for scripts that follow."""
    first = min(interval_s, tracker.thresholds.first_beat_s)
    for snap in frames(source, tracker, interval_s, first):
        emit(json.dumps(snap.to_dict()))
