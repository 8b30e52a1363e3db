"""Every Zenoh key expression of a run, in one place.

All keys live under `pabal/<run_id>/`, so two runs on one Zenoh network never hear each
other, and `pabal/<run_id>/**` is everything a run says (what pabal-monitor subscribes to).

    pabal/<run>/transitions/<buffer>   pub/sub  actor -> buffer i        TransitionChunk
    pabal/<run>/batch/<buffer>         query    learner -> buffer i      BatchRequest -> BatchReply
    pabal/<run>/gradients              pub/sub  learners -> owner        GradientMessage
    pabal/<run>/weights                pub/sub  owner -> learners        WeightsMessage (all groups)
    pabal/<run>/policy                 pub/sub  owner -> actors, eval    WeightsMessage (policy)
    pabal/<run>/episodes               pub/sub  actors -> launcher       EpisodeMessage
    pabal/<run>/eval                   pub/sub  evaluator -> launcher    EvalMessage
    pabal/<run>/heartbeat/<role>/<i>   pub/sub  every process -> all     Heartbeat
    pabal/<run>/control                pub/sub  launcher -> every process Control
"""

from __future__ import annotations

from pabal.messages import (
    BatchReply,
    BatchRequest,
    Control,
    EpisodeMessage,
    EvalMessage,
    GradientMessage,
    Heartbeat,
    TransitionChunk,
    WeightsMessage,
)
from pabal.transport.base import Channel

ROOT = "pabal"

# What each channel carries; receivers decode against this and reject anything else.
MESSAGE_TYPES: dict[Channel, type] = {
    Channel.TRANSITIONS: TransitionChunk,
    Channel.BATCH: BatchRequest,
    Channel.GRADIENTS: GradientMessage,
    Channel.WEIGHTS: WeightsMessage,
    Channel.POLICY: WeightsMessage,
    Channel.EPISODES: EpisodeMessage,
    Channel.EVAL: EvalMessage,
    Channel.HEARTBEAT: Heartbeat,
    Channel.CONTROL: Control,
}
REPLY_TYPES: dict[Channel, type] = {Channel.BATCH: BatchReply}


def prefix(run_id: str) -> str:
    return f"{ROOT}/{run_id}"


def key(run_id: str, channel: Channel, index: int | None = None) -> str:
    """The key of `channel`, addressed to `index` where the channel is per-instance."""
    base = f"{prefix(run_id)}/{channel.value}"
    return base if index is None else f"{base}/{index}"


def heartbeat(run_id: str, role: str, index: int) -> str:
    return f"{prefix(run_id)}/{Channel.HEARTBEAT.value}/{role}/{index}"


def all_heartbeats(run_id: str) -> str:
    return f"{prefix(run_id)}/{Channel.HEARTBEAT.value}/**"


def everything(run_id: str) -> str:
    return f"{prefix(run_id)}/**"
