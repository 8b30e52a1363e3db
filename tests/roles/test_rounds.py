"""The sync round plan: every round is computed by exactly its group, on weights no older than
the plan allows, and learners stepped in any order never deadlock."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from pabal.roles.rounds import RoundPlan


def test_one_round_in_flight_is_lockstep_over_all_learners():
    plan = RoundPlan(learners=6, rounds_in_flight=1)
    assert plan.groups == 1 and list(plan.members(7)) == [0, 1, 2, 3, 4, 5]
    assert plan.next_round(3, after=5, held=4) is None  # round 4 was sent: wait for version 5
    assert plan.next_round(3, after=5, held=5) == 5


def test_groups_take_rounds_in_turn():
    plan = RoundPlan(learners=6, rounds_in_flight=2, groups=2)
    assert list(plan.members(0)) == [0, 2, 4] and list(plan.members(1)) == [1, 3, 5]
    assert plan.next_round(1, after=0, held=0) == 1
    assert plan.next_round(1, after=2, held=0) is None  # round 3 needs version 2
    assert plan.newest_round(0, held=3) == 4 and plan.newest_round(1, held=3) == 3


def test_one_learner_per_round_takes_rounds_in_turn():
    plan = RoundPlan(learners=6, rounds_in_flight=2, groups=6)
    assert plan.next_round(3, after=0, held=0) is None  # round 3 needs version 2
    assert plan.next_round(3, after=0, held=2) == 3
    assert plan.newest_round(3, held=0) is None and plan.enabled_by(2) == 3


def test_learners_beyond_the_groups_are_spares_that_compute_nothing():
    plan = RoundPlan(learners=6, rounds_in_flight=2, groups=2, per_round=1)
    assert plan.active == 2 and list(plan.members(4)) == [0] and list(plan.members(5)) == [1]
    for spare in range(2, 6):
        assert plan.group_of(spare) is None
        assert plan.next_round(spare, after=0, held=9) is None
        assert plan.newest_round(spare, held=9) is None
        assert not plan.may_compute(spare, 3, 3)
    with pytest.raises(ValueError, match="groups of"):
        RoundPlan(learners=6, groups=4, per_round=2)


def test_the_default_plan_has_as_many_groups_as_rounds_in_flight():
    from pabal.config import TrainConfig
    from pabal.roles.rounds import round_plan

    def plan(**owner):
        return round_plan(TrainConfig.model_validate({"owner": owner}), 6)

    assert (plan().groups, plan().active) == (2, 2)  # sync, 2 rounds in flight
    lockstep = plan(rounds_in_flight=1)
    assert (lockstep.groups, lockstep.active, list(lockstep.members(3))) == (1, 1, [0])
    split = plan(rounds_in_flight=1, learners_per_round=6)
    assert list(split.members(0)) == [0, 1, 2, 3, 4, 5]
    assert plan(rounds_in_flight=4, learners_per_round=3).groups == 2  # 6 learners, 2 groups


def test_groups_must_split_the_learners_evenly():
    with pytest.raises(ValueError, match="equal groups"):
        RoundPlan(learners=6, groups=4)


@given(
    learners=st.integers(1, 8),
    rounds_in_flight=st.integers(1, 5),
    data=st.data(),
    order=st.lists(st.integers(0, 7), min_size=50, max_size=400),
)
def test_learners_stepped_in_any_order_make_progress_within_the_staleness_bound(
    learners, rounds_in_flight, data, order
):
    groups = data.draw(st.integers(1, learners))
    per_round = data.draw(st.integers(1, learners // groups))
    plan = RoundPlan(learners, rounds_in_flight, groups, per_round)
    version, pending = 0, {}  # the owner: next round to apply, shares by round
    after = [0] * learners

    def step(i: int) -> None:
        nonlocal version
        round_ = plan.next_round(i, after[i], version)
        if round_ is None:
            return
        assert plan.may_compute(i, round_, version)
        assert round_ >= version  # never a round already applied
        pending.setdefault(round_, set()).add(i)
        after[i] = round_ + 1
        while pending.get(version, set()) == set(plan.members(version)):
            del pending[version]
            version += 1

    for pick in order:
        step(pick % learners)
    for _ in range(3):  # each pass over all learners completes at least the current round
        before = version
        for i in range(learners):
            step(i)
        assert version > before
