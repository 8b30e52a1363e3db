"""Sync rounds: which learners compute update v, and on which weights.

Update v is round v. The learners form `groups` groups (learner i in group i % groups); round v
belongs to group v % groups, whose members each compute one share of its batch. A share of
round v may be computed on weights of version v - ahead to v (ahead = rounds_in_flight - 1), so
with ahead >= 1 the next rounds are computed while the owner applies the current one. One
round in flight is lockstep: every update is single mode's update exactly. At most
`rounds_in_flight` groups compute at once, so on a small machine several learners do not
crowd its cores.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RoundPlan:
    learners: int
    rounds_in_flight: int = 1
    groups: int = 1

    def __post_init__(self) -> None:
        if not 1 <= self.groups <= self.learners or self.learners % self.groups:
            raise ValueError(f"{self.learners} learners do not form {self.groups} equal groups")

    @property
    def ahead(self) -> int:
        return self.rounds_in_flight - 1

    def group_of(self, learner: int) -> int:
        return learner % self.groups

    def members(self, round_: int) -> range:
        """The learners that share round `round_`'s batch."""
        return range(round_ % self.groups, self.learners, self.groups)

    def may_compute(self, learner: int, round_: int, version: int) -> bool:
        """Whether `learner` may send a share of `round_` computed on weights of `version`."""
        return learner % self.groups == round_ % self.groups and 0 <= round_ - version <= self.ahead

    def enabled_by(self, version: int) -> int:
        """The group that weights of `version` newly let compute a round (v + ahead): the
        only group that needs them."""
        return (version + self.ahead) % self.groups

    def next_round(self, learner: int, after: int, held: int) -> int | None:
        """The learner's first round from max(after, held) on, if weights of version `held`
        may compute it; None means wait for newer weights."""
        start = max(after, held)
        round_ = start + (self.group_of(learner) - start) % self.groups
        return round_ if round_ <= held + self.ahead else None

    def newest_round(self, learner: int, held: int) -> int | None:
        """The learner's last round that weights of version `held` may compute, if any is
        not yet applied (with more groups than rounds in flight there may be none)."""
        top = held + self.ahead
        round_ = top - (top - self.group_of(learner)) % self.groups
        return round_ if round_ >= held else None
