"""Sequence numbers: how a subscription tells lost messages from forged or replayed ones.

Each sender numbers its messages per key from 0, and names itself with its incarnation
(`name#life`, a random tag per session), so a restarted process starts a new sequence rather
than looking like a jump backwards. A gap in one sender's sequence on one key is messages lost
on the way (`gaps/<channel>`). What no real sender can produce is refused instead, never
counted as a loss: a number at or below one already seen (a replay or a forgery), or a jump
larger than any sender could have published since its previous message. Authentication
(mutual TLS with per-role access control) is what stops a peer that copies a live sender's
name and numbers plausibly; this only keeps one bad envelope from moving the counters by 10^18.
"""

from __future__ import annotations

from collections import OrderedDict
from enum import Enum

# No key carries more than this many messages per second (a heartbeat is 1, a busy actor's
# transitions a few hundred), plus a margin for a burst after a pause.
MAX_RATE_HZ = 100_000
BURST = 10_000
# Senders remembered per subscription; forged names cannot grow it without bound.
MAX_SENDERS = 4096


class Verdict(Enum):
    NEXT = "next"
    GAP = "gap"
    REPLAYED = "replayed"
    IMPLAUSIBLE = "implausible"


class SequenceTracker:
    """The highest number seen per (sender, key), and when."""

    def __init__(self) -> None:
        self._last: OrderedDict[tuple[str, str], tuple[int, float]] = OrderedDict()

    def check(self, sender: str, key: str, seq: int, now: float) -> tuple[Verdict, int]:
        """The verdict on message `seq` and, for a gap, how many messages it says were lost.
        Refused numbers leave the record as it was."""
        slot = (sender, key)
        previous = self._last.get(slot)
        if previous is None:
            self._remember(slot, seq, now)
            return Verdict.NEXT, 0
        last, at = previous
        if seq <= last:
            return Verdict.REPLAYED, 0
        missing = seq - last - 1
        if missing > BURST + MAX_RATE_HZ * max(now - at, 0.0):
            return Verdict.IMPLAUSIBLE, 0
        self._remember(slot, seq, now)
        return (Verdict.GAP, missing) if missing else (Verdict.NEXT, 0)

    def _remember(self, slot: tuple[str, str], seq: int, now: float) -> None:
        self._last[slot] = (seq, now)
        self._last.move_to_end(slot)
        if len(self._last) > MAX_SENDERS:
            self._last.popitem(last=False)
