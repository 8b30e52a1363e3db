"""Every metric name a run writes to metrics.csv (and TensorBoard), declared once.

Names are `<role>/<what>`; both modes write the same ones for the same config
(`pabal.runtime.recorder`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

EPISODE_RETURN = "actor/episode_return"  # one row per finished training episode
EPISODE_LENGTH = "actor/episode_length"
# An exploring start's return (env kwarg `exploring_starts`): kept apart, since such an episode
# does not start where the task does and would lift the training return above the policy's.
EXPLORING_RETURN = "actor/exploring_return"
EVAL_SCORE = "eval/score"  # the paper's statistic: mean return of the best k of n episodes
EVAL_RETURN_MEAN = "eval/return_mean"  # mean return of all n
CRITIC_LOSS = "learner/critic_loss"
POLICY_LOSS = "learner/policy_loss"
Q_MEAN = "learner/q_mean"
Q_STD = "learner/q_std"
ENTROPY = "learner/entropy"
ALPHA = "learner/alpha"
# What a learner's gradients report (`Gradients.stats`); the owner takes no other names.
LEARNER_STATS = frozenset({CRITIC_LOSS, POLICY_LOSS, Q_MEAN, Q_STD, ENTROPY, ALPHA})
STALE_DROPPED = "owner/stale_dropped"  # gradients the owner dropped as computed on old weights
BUFFER_SIZE = "buffer/size"  # transitions stored, over all buffers


def outcome_rate(outcome: str) -> str:
    """The share of evaluation episodes that ended in `outcome` (merge env), e.g. success."""
    return f"eval/{outcome}_rate"


def rate_outcome(name: str) -> str | None:
    """The outcome whose `outcome_rate` `name` is, or None for any other metric."""
    if name.startswith("eval/") and name.endswith("_rate"):
        return name.removeprefix("eval/").removesuffix("_rate")
    return None


def learning_rate(group: str) -> str:
    """The owner's current learning rate of a parameter group (policy, critic, log_alpha)."""
    return f"owner/lr_{group}"


SUCCESS_RATE = outcome_rate("success")
# The merge env's episode outcomes, in the order tables and plots list them.
NAMED_OUTCOMES = ("success", "collision", "accel_lane_end", "off_road", "timeout")
# What an episode may report as its outcome: none (envs without outcomes, as Pendulum), one of
# the above, or "running" (the time limit ended it first).
OUTCOMES = frozenset({"", "running", *NAMED_OUTCOMES})


def outcome_rates(outcomes: Iterable[str]) -> dict[str, float]:
    """Fraction of each episode outcome; empty when the env reports none (Pendulum)."""
    named = [o for o in outcomes if o]
    if not named:
        return {}
    counts = Counter(named)
    order = [*NAMED_OUTCOMES, *sorted(set(counts) - set(NAMED_OUTCOMES))]
    return {o: counts[o] / len(named) for o in order}
