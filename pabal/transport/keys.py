"""Every Zenoh key expression of a run, in one place.

All keys live under `pabal/<run_id>/`, so two runs on one Zenoh network never hear each
other, and `pabal/<run_id>/**` is everything a run says (what pabal-monitor subscribes to).

    pabal/<run>/<channel>              a broadcast channel (gradients, weights, policy, ...)
    pabal/<run>/<channel>/<i>          an addressed one, to instance i (transitions, batch)
    pabal/<run>/heartbeat/<role>/<i>   heartbeats, by sender

What each channel carries and how it is delivered: `pabal.transport.channels.CHANNELS`.
"""

from __future__ import annotations

from pabal.transport.channels import Channel

ROOT = "pabal"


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
