"""What flows between roles. Frozen dataclasses of numpy arrays and plain numbers.

The in-process transport passes these objects as they are; the Zenoh transport encodes them
with msgpack (arrays as raw bytes with dtype and shape) under `SCHEMA_VERSION`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, NamedTuple, TypeVar

import numpy as np

SCHEMA_VERSION = 6  # 6: GroupMessage and ReadyMessage (owner.combine allreduce)

A = TypeVar("A")
B = TypeVar("B")


class Batch(NamedTuple, Generic[A]):
    """A sampled minibatch; `terminated` is 1.0 where the episode really ended (no bootstrap)."""

    obs: A
    action: A
    reward: A
    next_obs: A
    terminated: A


@dataclass(frozen=True)
class TransitionChunk:
    """Consecutive transitions from one actor, inserted into a buffer as one message."""

    actor: int
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray

    def __len__(self) -> int:
        return len(self.reward)


@dataclass(frozen=True)
class Gradients(Generic[A]):
    """Flat gradients of one batch: torch tensors where computed and applied, numpy arrays on
    the wire. Tagged with the learner, the weights (incarnation, version) used, the round
    (the owner's version the gradient is meant to update; under sync up to
    `owner.rounds_in_flight - 1` ahead of `version`, under async equal to it) and the number
    of transitions they average over (the owner weighs shares of a round by it)."""

    learner: int
    incarnation: int
    version: int
    round: int
    samples: int
    critic: A
    # Present every `delay` steps: the policy and temperature move together (Algorithm 1).
    policy: A | None
    log_alpha: A | None
    batch_mean_std: A
    stats: dict[str, float] = field(default_factory=dict)

    def map(self, convert: Callable[[A], B]) -> Gradients[B]:
        """The same gradients with every array converted (e.g. to numpy for the wire)."""

        def opt(x: A | None) -> B | None:
            return None if x is None else convert(x)

        return Gradients(
            learner=self.learner,
            incarnation=self.incarnation,
            version=self.version,
            round=self.round,
            samples=self.samples,
            critic=convert(self.critic),
            policy=opt(self.policy),
            log_alpha=opt(self.log_alpha),
            batch_mean_std=convert(self.batch_mean_std),
            stats=self.stats,
        )


@dataclass(frozen=True)
class WeightsMessage:
    """Flat weight vectors by group, stamped with the owner's incarnation and version.

    The version is the owner's update count. A restarted owner continues from its last
    checkpoint under a new, larger incarnation, so (incarnation, version) only ever grows
    even when the version steps back to the checkpoint's.
    """

    incarnation: int
    version: int
    groups: dict[str, np.ndarray]


@dataclass(frozen=True)
class EpisodeMessage:
    """One finished training episode, for logs and the monitor."""

    actor: int
    env_steps: int
    episode_return: float
    length: int
    outcome: str = ""
    # The env started it somewhere other than where the task starts (an exploring start):
    # its return and outcome say nothing about how the policy does the task.
    exploring_start: bool = False


@dataclass(frozen=True)
class EvalMessage:
    """An evaluation of the weights at `version`: the paper's mean of the best k of n returns."""

    version: int
    returns: tuple[float, ...]
    score: float
    outcomes: tuple[str, ...] = ()


@dataclass(frozen=True)
class BatchRequest:
    """A learner asks a buffer for a batch of this size."""

    batch_size: int


@dataclass(frozen=True)
class BatchReply:
    """A buffer's answer: a batch, or None while it is too empty or the ratio says wait."""

    batch: Batch | None


@dataclass(frozen=True)
class FlowMessage:
    """A buffer's replay-ratio state: how many more transitions it takes now before inserts
    would run ahead of sampling by more than the tolerance. Each actor may send a buffer its
    share of that credit and then waits for the next message, so that actors can run ahead of
    a slow (or starved) buffer by at most that credit; they start acting only once a buffer has
    said it listens."""

    buffer: int
    credit: int


@dataclass(frozen=True)
class GroupMessage:
    """The parameter owner's word on who reduces together (owner.combine allreduce): the
    learners `members` (rank = position) form group `generation` of owner life `incarnation`,
    meeting at the rendezvous store on loopback `port`."""

    incarnation: int
    generation: int
    members: tuple[int, ...]
    port: int


@dataclass(frozen=True)
class ReadyMessage:
    """A learner outside any group, ready to join the next one (sent until it is in one)."""

    learner: int


@dataclass(frozen=True)
class Heartbeat:
    """Once a second from every process: who it is and its counters (for pabal-monitor)."""

    role: str
    index: int
    host: str
    pid: int
    state: str
    uptime_s: float
    restarts: int
    counters: dict[str, float]


@dataclass(frozen=True)
class Control:
    """A command from the launcher to every process of the run: `STOP` (interrupted, or a
    process told to leave), or `FINISH` (the budget is reached: the evaluator scores the
    newest policy before it leaves, as single mode's does)."""

    command: str

    @property
    def ends_run(self) -> bool:
        return self.command in (STOP, FINISH)


STOP, FINISH = "stop", "finish"
