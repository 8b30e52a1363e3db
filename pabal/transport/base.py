"""The interface every transport implements: named channels, optional per-index addressing.

Roles talk only through this, so the same role classes run in one process (`InProcTransport`)
or as separate processes over Zenoh. Channel names are the logical wiring; a transport maps
them to its own addresses.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from typing import Any, Protocol


class Channel(StrEnum):
    """Who sends what to whom."""

    TRANSITIONS = "transitions"  # actor -> buffer[i]: TransitionChunk
    BATCH = "batch"  # learner -> buffer[i], a request answered with a Batch (or None)
    GRADIENTS = "gradients"  # learner -> parameter owner: GradientMessage
    WEIGHTS = "weights"  # parameter owner -> learners: WeightsMessage, every group
    POLICY = "policy"  # parameter owner -> actors and evaluator: WeightsMessage, policy only
    EPISODES = "episodes"  # actor -> logger and monitor: EpisodeMessage
    EVAL = "eval"  # evaluator -> logger and monitor: EvalMessage
    HEARTBEAT = "heartbeat"  # every process -> launcher and monitor: Heartbeat
    CONTROL = "control"  # launcher -> every process: Control


class Subscription(Protocol):
    """One subscriber's queue of received messages."""

    def drain(self, limit: int | None = None) -> list:
        """Take what has arrived (oldest first), at most `limit` messages."""


class Transport(Protocol):
    """Non-blocking message passing between roles."""

    def subscribe(self, channel: Channel, index: int | None = None) -> Subscription:
        """Start receiving `channel` (addressed to `index`, when given); every subscriber
        gets every message."""

    def publish(self, channel: Channel, message: Any, index: int | None = None) -> None:
        """Send without blocking; a full queue drops and counts."""

    def wanted(self, channel: Channel) -> bool:
        """Whether anyone subscribes to `channel`, so producers can skip building a message."""

    def serve(self, channel: Channel, index: int, handler: Callable[[Any], Any]) -> None:
        """Answer requests on `channel` addressed to `index` with `handler(request)`."""

    def request(self, channel: Channel, index: int, payload: Any) -> Any | None:
        """Ask the server at `index`; None when it has nothing (or is unreachable)."""

    def pump(self) -> None:
        """Answer requests that arrived for `serve` handlers; call it from the role's loop."""

    def counters(self) -> dict[str, int]:
        """Transport-level counts (e.g. dropped messages), for telemetry."""
