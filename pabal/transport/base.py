"""The interface every transport implements: named channels, optional per-index addressing.

Roles talk only through this, so the same role classes run in one process (`InProcTransport`)
or as separate processes over Zenoh. The channels and their delivery rules are declared in
`pabal.transport.channels`; a transport maps them to its own addresses.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, TypeVar

from pabal.messages import Scope
from pabal.transport.channels import Channel

__all__ = ["Channel", "Subscription", "Transport"]

M = TypeVar("M")


class Subscription(Protocol[M]):
    """One subscriber's queue of received messages, of the channel's message type (typed
    where it is held: `self._flow: Subscription[FlowMessage] = transport.subscribe(...)`)."""

    def drain(self, limit: int | None = None) -> list[M]:
        """Take what has arrived (oldest first), at most `limit` messages."""


class Transport(Protocol):
    """Non-blocking message passing between roles."""

    # What the run's processes can send: a received message outside it (`Scope`, each
    # message's `fault`) is refused and counted as `rejected/<channel>` and
    # `wire_error/meaning`, like one that does not decode. None: only the wire is checked.
    scope: Scope | None

    def subscribe(self, channel: Channel, index: int | None = None) -> Subscription[Any]:
        """Start receiving `channel` (addressed to `index`, when given); every subscriber
        gets every message."""

    def publish(self, channel: Channel, message: Any, index: int | None = None) -> None:
        """Send without blocking; a full queue drops and counts."""

    def wanted(self, channel: Channel, index: int | None = None) -> bool:
        """Whether anyone subscribes to `channel` (addressed to `index`), so producers can skip
        building a message."""

    def serve(self, channel: Channel, index: int, handler: Callable[[Any], Any]) -> None:
        """Answer requests on `channel` addressed to `index` with `handler(request)`."""

    def request(self, channel: Channel, index: int, payload: Any) -> Callable[[], Any | None]:
        """Ask the server at `index` now; calling the result waits for the reply, None when it
        has nothing (or is unreachable). A caller keeps a request in flight while it works."""

    def pump(self) -> None:
        """Answer requests that arrived for `serve` handlers; call it from the role's loop."""

    def counters(self) -> dict[str, int]:
        """Transport-level counts (e.g. dropped messages), for telemetry."""
