"""Every channel between roles and its delivery rules, declared once.

The in-process and Zenoh transports, the key layout (`keys`), the wire's type registry
(`wire.WIRE_TYPES`) and the monitor all read this table; nothing else lists channels.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from functools import partial
from typing import Any

from pabal import messages
from pabal.config import ROLES


class Channel(StrEnum):
    """Logical wiring; see `CHANNELS` for who sends what to whom."""

    TRANSITIONS = "transitions"
    BATCH = "batch"
    GRADIENTS = "gradients"
    WEIGHTS = "weights"
    POLICY = "policy"
    EPISODES = "episodes"
    EVAL = "eval"
    FLOW = "flow"
    GROUP = "group"
    READY = "ready"
    HEARTBEAT = "heartbeat"
    CONTROL = "control"


# Who takes part, by process identity: the roles, each node's launcher and pabal-monitor. The
# router's access control (`pabal.transport.acl`) is derived from the table below.
IDENTITIES = (*ROLES, "launcher", "monitor")


@dataclass(frozen=True)
class ChannelSpec:
    """What a channel carries, who sends and receives it, and how it may be delivered."""

    senders: tuple[str, ...]  # for a request (query) channel: who asks
    receivers: tuple[str, ...]  # for a request channel: who answers
    message: type  # what receivers decode against; anything else is rejected
    reply: type | None = None  # a request answered with this (query), not pub/sub
    addressed: bool = False  # one key per receiving instance (buffer i, group g), not a broadcast
    keep_last: int | None = None  # only the newest n matter: older ones are superseded
    droppable: bool = False  # may be dropped under congestion; otherwise publishers block
    # What a message may mean, where the message type's own `fault` is not all of it.
    meaning: Callable[[Any, messages.Scope], str | None] | None = None

    def fault(self, message: Any, scope: messages.Scope) -> str | None:
        """Why no process of the run could have sent `message` (or, on a request channel, its
        reply) on this channel; None if one could."""
        check = self.meaning or type(message).fault
        return check(message, scope)


CHANNELS: dict[Channel, ChannelSpec] = {
    Channel.TRANSITIONS: ChannelSpec(
        ("actor",), ("buffer",), messages.TransitionChunk, addressed=True
    ),
    Channel.BATCH: ChannelSpec(
        ("learner",),
        ("buffer",),
        messages.BatchRequest,
        reply=messages.BatchReply,
        addressed=True,
    ),
    Channel.GRADIENTS: ChannelSpec(("learner",), ("owner",), messages.Gradients),
    # Addressed to a learner group (pabal/roles/rounds.py): a sync version goes to the group
    # it lets compute a new round, so each learner decodes only the versions it computes on.
    Channel.WEIGHTS: ChannelSpec(
        ("owner",),
        ("learner",),
        messages.WeightsMessage,
        addressed=True,
        keep_last=1,
        droppable=True,
    ),
    # The policy alone, for actors and the evaluator.
    Channel.POLICY: ChannelSpec(
        ("owner",),
        ("actor", "evaluator"),
        messages.WeightsMessage,
        keep_last=1,
        droppable=True,
        meaning=partial(messages.WeightsMessage.fault, groups=("policy",)),
    ),
    Channel.EPISODES: ChannelSpec(("actor",), ("launcher", "monitor"), messages.EpisodeMessage),
    Channel.EVAL: ChannelSpec(("evaluator",), ("launcher", "monitor"), messages.EvalMessage),
    # Sent on every change and again every FLOW_INTERVAL_S, so a lost one is soon repeated.
    Channel.FLOW: ChannelSpec(("buffer",), ("actor",), messages.FlowMessage, droppable=True),
    # owner.combine allreduce: who forms the learners' next collective (pabal/roles/reducing.py),
    # and the learners waiting to be in one.
    Channel.GROUP: ChannelSpec(
        ("owner",), ("learner",), messages.GroupMessage, keep_last=1, droppable=True
    ),
    Channel.READY: ChannelSpec(("learner",), ("owner",), messages.ReadyMessage, droppable=True),
    Channel.HEARTBEAT: ChannelSpec(
        ROLES, ("launcher", "monitor"), messages.Heartbeat, droppable=True
    ),
    Channel.CONTROL: ChannelSpec(("launcher",), (*ROLES, "launcher"), messages.Control),
}

KEEP_LAST: dict[Channel, int] = {
    c: s.keep_last for c, s in CHANNELS.items() if s.keep_last is not None
}
DROPPABLE: frozenset[Channel] = frozenset(c for c, s in CHANNELS.items() if s.droppable)
