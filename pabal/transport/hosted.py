"""The transport of a process that hosts several roles: between them messages pass by reference,
and Zenoh carries only what leaves the process.

The parameter owner's process hosts learner 0 (`pabal.config.processes`): its gradients then
reach the owner without being packed, sent through the router and unpacked, and it computes on
the owner's own model, so no weights are sent to it at all.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pabal.messages import Scope
from pabal.transport.base import Channel
from pabal.transport.channels import KEEP_LAST
from pabal.transport.inproc import InProcSubscription, InProcTransport
from pabal.transport.zenoh_transport import ZenohSubscription, ZenohTransport


class HostedSubscription:
    """What this process's roles sent, then what came from other processes."""

    def __init__(self, local: InProcSubscription[Any], remote: ZenohSubscription) -> None:
        self.local = local
        self.remote = remote
        self._keep = KEEP_LAST.get(local.channel)

    def drain(self, limit: int | None = None) -> list[Any]:
        out = self.local.drain(limit)
        if limit is None or len(out) < limit:
            out += self.remote.drain(None if limit is None else limit - len(out))
        return out if self._keep is None else out[-self._keep :]


class HostedTransport:
    """An `InProcTransport` for the roles of this process beside the process's Zenoh session
    (opened with `remote_only`, so a message is never delivered twice)."""

    def __init__(self, remote: ZenohTransport) -> None:
        self.remote = remote
        self.local = InProcTransport(scope=remote.scope)
        self.run = remote.run

    @property
    def scope(self) -> Scope | None:
        """What the run can send, checked on both sides."""
        return self.remote.scope

    @scope.setter
    def scope(self, scope: Scope | None) -> None:
        self.remote.scope = self.local.scope = scope

    def subscribe(self, channel: Channel, index: int | None = None) -> HostedSubscription:
        return HostedSubscription(
            self.local.subscribe(channel, index), self.remote.subscribe(channel, index)
        )

    def publish(self, channel: Channel, message: Any, index: int | None = None) -> None:
        """By reference to this process's subscribers; over Zenoh unless they are the only
        ones (a message nobody else wants is not packed)."""
        if self.local.wanted(channel, index):
            self.local.publish(channel, message, index)
            if not self.remote.wanted(channel, index):
                return
        self.remote.publish(channel, message, index)

    def wanted(self, channel: Channel, index: int | None = None) -> bool:
        return self.local.wanted(channel, index) or self.remote.wanted(channel, index)

    def serve(self, channel: Channel, index: int, handler: Callable[[Any], Any]) -> None:
        self.local.serve(channel, index, handler)
        self.remote.serve(channel, index, handler)

    def request(self, channel: Channel, index: int, payload: Any) -> Callable[[], Any | None]:
        if self.local.serves(channel, index):
            return self.local.request(channel, index, payload)
        return self.remote.request(channel, index, payload)

    # What only the process's session has: its loop, its counters, raw keys (heartbeats).
    def publish_key(self, key_expr: str, channel: Channel, message: Any) -> None:
        self.remote.publish_key(key_expr, channel, message)

    def subscribe_key(self, key_expr: str, channel: Channel) -> ZenohSubscription:
        return self.remote.subscribe_key(key_expr, channel)

    def pump(self) -> None:
        self.remote.pump()

    def wait(self, timeout_s: float) -> None:
        self.remote.wait(timeout_s)

    def counters(self) -> dict[str, int]:
        return {**self.local.counters(), **self.remote.counters()}

    def close(self) -> None:
        self.remote.close()
