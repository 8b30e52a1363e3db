"""Heartbeats: every process says who it is and what it has done, once a second."""

from __future__ import annotations

import os
import socket
import time
from typing import Any, Protocol

from pabal.messages import Heartbeat
from pabal.transport import keys
from pabal.transport.base import Channel


class KeyedTransport(Protocol):
    """A transport that publishes on explicit keys under a run's prefix (Zenoh's, or a
    process's `HostedTransport` around it): heartbeats go to a key per role and index."""

    run: str

    def publish_key(self, key_expr: str, channel: Channel, message: Any) -> None: ...

    def counters(self) -> dict[str, int]: ...


HEARTBEAT_INTERVAL_S = 1.0


class Heartbeater:
    """Publishes a `Heartbeat` on `pabal/<run>/heartbeat/<role>/<index>` when one is due."""

    def __init__(
        self,
        transport: KeyedTransport,
        role: str,
        index: int,
        restarts: int,
        with_transport: bool = True,
    ) -> None:
        self.transport = transport
        self.with_transport = with_transport  # one heartbeat per process carries its counters
        self.role = role
        self.index = index
        self.restarts = restarts
        self.started = time.monotonic()
        self.host = socket.gethostname()
        self.key = keys.heartbeat(transport.run, role, index)
        self._next = 0.0

    def maybe_beat(self, counters: dict[str, float], state: str = "running") -> None:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + HEARTBEAT_INTERVAL_S
            self.beat(counters, state)

    def beat(self, counters: dict[str, float], state: str) -> None:
        own = self.transport.counters() if self.with_transport else {}
        merged = {**counters, **{k: float(v) for k, v in own.items()}}
        message = Heartbeat(
            role=self.role,
            index=self.index,
            host=self.host,
            pid=os.getpid(),
            state=state,
            uptime_s=time.monotonic() - self.started,
            restarts=self.restarts,
            counters=merged,
        )
        self.transport.publish_key(self.key, Channel.HEARTBEAT, message)
