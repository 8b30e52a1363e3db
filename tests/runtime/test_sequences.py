"""Sequence numbers: gaps are losses; replays and impossible jumps are refused, not counted."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from pabal.transport import sequences
from pabal.transport.sequences import BURST, MAX_RATE_HZ, SequenceTracker, Verdict


def test_gaps_count_what_was_lost_and_a_new_life_starts_afresh():
    t = SequenceTracker()
    assert t.check("actor-0#a", "k", 0, now=0.0) == (Verdict.NEXT, 0)
    assert t.check("actor-0#a", "k", 1, now=0.1) == (Verdict.NEXT, 0)
    assert t.check("actor-0#a", "k", 5, now=0.2) == (Verdict.GAP, 3)
    assert t.check("actor-0#b", "k", 0, now=0.3) == (Verdict.NEXT, 0)  # restarted
    assert t.check("actor-0#a", "other", 0, now=0.3) == (Verdict.NEXT, 0)  # per key


def test_replays_and_impossible_jumps_are_refused_and_change_nothing():
    t = SequenceTracker()
    t.check("owner-0#a", "k", 10, now=0.0)
    assert t.check("owner-0#a", "k", 10, now=0.1) == (Verdict.REPLAYED, 0)
    assert t.check("owner-0#a", "k", 3, now=0.1) == (Verdict.REPLAYED, 0)
    assert t.check("owner-0#a", "k", 2**63, now=0.1) == (Verdict.IMPLAUSIBLE, 0)
    assert t.check("owner-0#a", "k", 11, now=0.2) == (Verdict.NEXT, 0)  # the real next one


def test_how_large_a_jump_is_plausible_grows_with_the_time_since_the_last_message():
    t = SequenceTracker()
    t.check("s", "k", 0, now=0.0)
    assert t.check("s", "k", BURST + 2, now=0.0)[0] is Verdict.IMPLAUSIBLE
    assert t.check("s", "k", BURST + 1, now=0.0) == (Verdict.GAP, BURST)
    late = BURST + 1 + MAX_RATE_HZ * 10
    assert t.check("s", "k", late + 1, now=10.0) == (Verdict.GAP, late - BURST - 1)


def test_forged_names_cannot_grow_the_record_without_bound(monkeypatch):
    monkeypatch.setattr(sequences, "MAX_SENDERS", 3)
    t = SequenceTracker()
    for n in range(10):
        t.check(f"forged-{n}", "k", 0, now=0.0)
    assert len(t._last) == 3
    assert t.check("forged-9", "k", 0, now=0.0)[0] is Verdict.REPLAYED  # the newest are kept


@given(st.lists(st.integers(0, 2**64), max_size=50))
def test_no_sequence_of_numbers_counts_more_gaps_than_the_highest_accepted(numbers):
    t = SequenceTracker()
    lost, highest = 0, None
    for seq in numbers:
        verdict, missing = t.check("s", "k", seq, now=0.0)
        lost += missing
        if verdict in (Verdict.NEXT, Verdict.GAP):
            assert highest is None or seq > highest
            highest = seq
    assert lost <= (0 if highest is None else highest) and lost <= BURST * len(numbers)
