"""In-process transport: bounded deques and direct calls, for single-process mode and tests.

Messages pass by reference, never encoded, but their meaning is checked as the Zenoh
transport's are (`scope`), as they arrive: a role's bug is refused and counted, not queued,
so on a keep-last channel it never pushes out the message before it.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from pabal.messages import Scope
from pabal.transport.base import Channel
from pabal.transport.channels import KEEP_LAST
from pabal.wire import WireError, check_meaning, count_rejected

M = TypeVar("M")


class InProcSubscription(Generic[M]):
    """A bounded queue of what means what the run can send; when full, the oldest message is
    dropped and counted."""

    def __init__(
        self,
        channel: Channel,
        maxlen: int,
        counts: Counter[str],
        scope: Callable[[], Scope | None] = lambda: None,
    ) -> None:
        self.channel = channel
        self.queue: deque[M] = deque(maxlen=maxlen)
        self._counts = counts
        self._scope = scope

    def put(self, message: M) -> None:
        if not _meaningful(self.channel, message, self._scope(), self._counts):
            return
        if len(self.queue) == self.queue.maxlen and self.channel not in KEEP_LAST:
            self._counts[f"dropped/{self.channel.value}"] += 1
        self.queue.append(message)

    def drain(self, limit: int | None = None) -> list[M]:
        n = len(self.queue) if limit is None else min(limit, len(self.queue))
        return [self.queue.popleft() for _ in range(n)]


class InProcTransport:
    """Every role of one process shares one instance; messages are passed by reference."""

    def __init__(self, queue_size: int = 1024, scope: Scope | None = None) -> None:
        self.queue_size = queue_size
        # What the run can send (None: anything); set by `pabal.runtime.drivers.host`.
        self.scope = scope
        self._subs: dict[tuple[Channel, int | None], list[InProcSubscription[Any]]] = {}
        self._handlers: dict[tuple[Channel, int], Callable[[Any], Any]] = {}
        self._counts: Counter[str] = Counter()

    def subscribe(self, channel: Channel, index: int | None = None) -> InProcSubscription[Any]:
        sub: InProcSubscription[Any] = InProcSubscription(
            channel, KEEP_LAST.get(channel, self.queue_size), self._counts, lambda: self.scope
        )
        self._subs.setdefault((channel, index), []).append(sub)
        return sub

    def publish(self, channel: Channel, message: Any, index: int | None = None) -> None:
        for sub in self._subs.get((channel, index), ()):
            sub.put(message)

    def wanted(self, channel: Channel, index: int | None = None) -> bool:
        return bool(self._subs.get((channel, index)))

    def serve(self, channel: Channel, index: int, handler: Callable[[Any], Any]) -> None:
        self._handlers[(channel, index)] = handler

    def serves(self, channel: Channel, index: int) -> bool:
        return (channel, index) in self._handlers

    def request(self, channel: Channel, index: int, payload: Any) -> Callable[[], Any | None]:
        """The handler runs when the reply is read, so one process's order stays the caller's."""
        handler = self._handlers.get((channel, index))
        return lambda: None if handler is None else self._answer(channel, handler, payload)

    def _answer(self, channel: Channel, handler: Callable[[Any], Any], payload: Any) -> Any:
        """The handler's reply, if request and reply both mean what the run can send."""
        if not _meaningful(channel, payload, self.scope, self._counts):
            return None
        reply = handler(payload)
        return reply if _meaningful(channel, reply, self.scope, self._counts) else None

    def pump(self) -> None:
        """Requests are answered synchronously in `request`; nothing waits here."""

    def counters(self) -> dict[str, int]:
        return dict(self._counts)


def _meaningful(channel: Channel, message: Any, scope: Scope | None, counts: Counter) -> bool:
    """Whether `message` may be delivered; if not, it is counted as the wire counts it."""
    try:
        check_meaning(channel, message, scope)
    except WireError as exc:
        count_rejected(counts, channel, exc)
        return False
    return True
