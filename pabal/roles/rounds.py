"""Sync rounds: which learners compute update v, and on which weights.

Update v is round v. The first groups x per_round learners form `groups` groups (learner i in
group i % groups); round v belongs to group v % groups, whose members each compute one share of
its batch. A share of round v may be computed on weights of version v - ahead to v (ahead =
rounds_in_flight - 1), so with ahead >= 1 the next rounds are computed while the owner applies
the current one. One round in flight is lockstep: every update is single mode's update exactly.

At most `rounds_in_flight` groups compute at once, so more groups than that add no
concurrency, only weight transfers: `round_plan` forms rounds_in_flight groups
and leaves the other learners as spares, which compute nothing. Learner 0 is then in every
other round (every round in lockstep), and it computes on the owner's own model when it runs
in the owner's process, and then only the current round (`LearnerRole`): the other groups'
rounds are the ones computed ahead.
"""

from __future__ import annotations

from dataclasses import dataclass

from pabal.config import TrainConfig


@dataclass(frozen=True)
class RoundPlan:
    learners: int
    rounds_in_flight: int = 1
    groups: int = 1
    per_round: int | None = None  # learners per group; None: all learners in the groups

    def __post_init__(self) -> None:
        if self.per_round is None:
            if not 1 <= self.groups <= self.learners or self.learners % self.groups:
                raise ValueError(f"{self.learners} learners do not form {self.groups} equal groups")
        elif not (self.groups >= 1 and self.per_round >= 1 and self.active <= self.learners):
            raise ValueError(
                f"{self.learners} learners do not form {self.groups} groups of {self.per_round}"
            )

    @property
    def ahead(self) -> int:
        return self.rounds_in_flight - 1

    @property
    def active(self) -> int:
        """Learners that compute; the rest are spares."""
        if self.per_round is None:
            return self.learners
        return self.groups * self.per_round

    def group_of(self, learner: int) -> int | None:
        """The learner's group, None for a spare."""
        return learner % self.groups if learner < self.active else None

    def members(self, round_: int) -> range:
        """The learners that share round `round_`'s batch."""
        return range(round_ % self.groups, self.active, self.groups)

    def may_compute(self, learner: int, round_: int, version: int) -> bool:
        """Whether `learner` may send a share of `round_` computed on weights of `version`."""
        group = self.group_of(learner)
        return group == round_ % self.groups and 0 <= round_ - version <= self.ahead

    def enabled_by(self, version: int) -> int:
        """The group that weights of `version` newly let compute a round (v + ahead): the
        only group that needs them."""
        return (version + self.ahead) % self.groups

    def next_round(self, learner: int, after: int, held: int) -> int | None:
        """The learner's first round from max(after, held) on, if weights of version `held`
        may compute it; None means wait for newer weights."""
        group = self.group_of(learner)
        if group is None:
            return None
        start = max(after, held)
        round_ = start + (group - start) % self.groups
        return round_ if round_ <= held + self.ahead else None

    def newest_round(self, learner: int, held: int) -> int | None:
        """The learner's last round that weights of version `held` may compute, if any is
        not yet applied (with more groups than rounds in flight there may be none)."""
        group = self.group_of(learner)
        if group is None:
            return None
        top = held + self.ahead
        round_ = top - (top - group) % self.groups
        return round_ if round_ >= held else None


def round_plan(cfg: TrainConfig, num_learners: int) -> RoundPlan | None:
    """Under owner.combine sync, who computes which round (None under async): as many groups
    as rounds in flight (more would add weight transfers, not concurrency), the learners
    beyond them spares."""
    owner = cfg.owner
    if owner.combine != "sync":
        return None
    per_round = min(owner.learners_per_round or 1, num_learners)  # one learner in single mode
    in_flight = owner.rounds_in_flight or 1
    groups = max(1, min(num_learners // per_round, in_flight))
    return RoundPlan(num_learners, in_flight, groups, per_round)
