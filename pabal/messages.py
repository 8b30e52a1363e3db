"""What flows between roles. Frozen dataclasses of numpy arrays and plain numbers.

The in-process transport passes these objects as they are; the Zenoh transport encodes them
with msgpack (arrays as raw bytes with dtype and shape) under `SCHEMA_VERSION`.

Each message also says what its fields may mean (`fault`): which values the run's own
processes can send, as bounded by the run's `Scope`. Transports refuse the rest where they
are received, as they refuse what does not decode, so no role ever acts on them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

from pabal import metrics
from pabal.config import ROLES, TrainConfig

SCHEMA_VERSION = 6  # 6: GroupMessage and ReadyMessage (owner.combine allreduce)

# A buffer's insert credit without a replay ratio; no buffer grants more.
UNLIMITED_CREDIT = 2**31 - 1
# Larger gradient entries would overflow Adam's float32 second moment (g^2 > 3.4e38) and kill
# those coordinates for good; anything below is left to Adam, which is invariant to scale.
MAX_ABS_GRADIENT = 1e15
# A run's owner is stopped within seconds of its budget: no version it issues is further past.
VERSION_HEADROOM = 1_000_000
# An owner's incarnation is its start time in microseconds (`OwnerDriver`); a cluster's clocks
# may differ by this much, and none issues one from further in the future.
CLOCK_SKEW_S = 3600.0
HEARTBEAT_STATES = ("starting", "running", "stopping", "stopped")
# A heartbeat's counters are counts (whole, from 0, exact in a float), but for these
# measurements (a return, the learner's statistics, the owner's rates) and the versions.
MEASUREMENTS = ("last_return", "learner/", "owner/")
MAX_COUNT = 2**53
VERSIONS = {"weight_version": -1, "updates": 0, "resumed_from": 0}  # the least each may be
F32, U8 = np.dtype("<f4"), np.dtype("|u1")


@dataclass(frozen=True)
class Shapes:
    """The env's and the model's sizes: the arrays that messages between roles carry."""

    obs_dim: int
    act_dim: int
    weights: Mapping[str, int]  # the flat size of each weight group (`DSACModel.GROUPS`)


@dataclass(frozen=True)
class Scope:
    """What the processes of one run can send: each message's `fault` checks its fields
    against it."""

    actors: int
    buffers: int
    learners: int
    max_version: int  # the budget and VERSION_HEADROOM
    max_chunk: int  # transitions in one chunk (a chunk and an episode's n-step tail)
    max_batch: int  # the batch a learner asks for
    episode_steps: int  # env.max_episode_steps
    eval_episodes: int
    shapes: Shapes | None = None  # None where no env is made (launcher, monitor): no arrays
    clock: Callable[[], float] = time.time  # wall clock, for incarnations

    @classmethod
    def of(cls, cfg: TrainConfig, shapes: Shapes | None = None) -> Scope:
        """The run of `cfg`; its arrays are those of `shapes` (`pabal.builder.scope`)."""
        t = cfg.topology
        return cls(
            actors=t.actors,
            buffers=t.buffers,
            learners=t.learners,
            max_version=cfg.budget.updates + VERSION_HEADROOM,
            max_chunk=cfg.actor.chunk_size + cfg.algo.n_step - 1,  # a chunk, an n-step tail
            max_batch=cfg.algo.batch_size,
            episode_steps=cfg.env.max_episode_steps,
            eval_episodes=cfg.eval.episodes,
            shapes=shapes,
        )

    def count(self, role: str) -> int:
        """How many processes of `role` the run has."""
        return {"actor": self.actors, "buffer": self.buffers, "learner": self.learners}.get(role, 1)

    def incarnation_fault(self, incarnation: int) -> str | None:
        latest = int((self.clock() + CLOCK_SKEW_S) * 1e6)
        return _within(incarnation, 0, latest, "incarnation")


def _first(*faults: str | None) -> str | None:
    return next((f for f in faults if f is not None), None)


def _within(value: float, low: float, high: float, what: str) -> str | None:
    return None if low <= value <= high else f"{what} {value} outside {low}..{high}"


def _index(value: int, count: int, what: str) -> str | None:
    return _within(value, 0, count - 1, what)


def _one_of(value: Any, known: Collection[Any], what: str) -> str | None:
    return None if value in known else f"{what} {repr(value)[:40]} not one of {sorted(known)}"


def _known(names: Collection[str], known: Collection[str], what: str) -> str | None:
    unknown = set(names) - set(known)
    return f"{what} {sorted(unknown)} unknown" if unknown else None


def _array(a: np.ndarray, shape: tuple[int, ...], dtype: np.dtype, what: str) -> str | None:
    if a.shape == shape and a.dtype == dtype:
        return None
    return f"{what} is {a.dtype.str}{list(a.shape)}, expected {dtype.str}{list(shape)}"


def _flags(a: np.ndarray, n: int, dtype: np.dtype, what: str) -> str | None:
    """0 or 1 each, as termination and truncation are."""
    wrong = _array(a, (n,), dtype, what)
    return wrong or (None if ((a == 0) | (a == 1)).all() else f"{what} holds values besides 0, 1")


def _gradient(a: np.ndarray, size: int, what: str) -> str | None:
    """One group's gradient: its size, finite (a hosted learner's is never decoded), and within
    what Adam can take."""
    wrong = _array(a, (size,), F32, what)
    if wrong or not a.size:
        return wrong
    finite = np.isfinite(a).all() and np.abs(a).max() <= MAX_ABS_GRADIENT
    return None if finite else f"{what} is not finite or above {MAX_ABS_GRADIENT:g}"


def _counter(name: str, value: float, scope: Scope) -> str | None:
    if name.startswith(MEASUREMENTS):
        return None
    if name in VERSIONS:
        return _within(value, VERSIONS[name], scope.max_version, name)
    return _within(value, 0, MAX_COUNT, name)


def _rows(a: np.ndarray) -> int:
    """The length of a vector; -1 for any other shape."""
    return a.shape[0] if a.ndim == 1 else -1


def _shapes(scope: Scope) -> Shapes | str:
    return scope.shapes if scope.shapes is not None else "arrays: no env known to check them"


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

    def fault(self, scope: Scope) -> str | None:
        """Why no actor of the run could have sent this chunk (None: one could)."""
        shapes = _shapes(scope)
        if isinstance(shapes, str):
            return shapes
        n, obs, act = _rows(self.reward), shapes.obs_dim, shapes.act_dim
        return _first(
            _index(self.actor, scope.actors, "actor"),
            _within(n, 1, scope.max_chunk, "transitions"),
            _array(self.obs, (n, obs), F32, "obs"),
            _array(self.action, (n, act), F32, "action"),
            _array(self.reward, (n,), F32, "reward"),
            _array(self.next_obs, (n, obs), F32, "next_obs"),
            _flags(self.terminated, n, U8, "terminated"),
            _flags(self.truncated, n, U8, "truncated"),
        )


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

    def fault(self: Gradients[np.ndarray], scope: Scope) -> str | None:
        """Why no learner of the run could have sent these gradients: sizes of the model,
        magnitudes Adam can take, the policy and temperature together, known statistics.
        Whether the owner takes them (their round, its version) is the owner's to say."""
        shapes = _shapes(scope)
        if isinstance(shapes, str):
            return shapes
        sizes = shapes.weights
        parts = {"critic": self.critic, "policy": self.policy, "log_alpha": self.log_alpha}
        return _first(
            _index(self.learner, scope.learners, "learner"),
            _within(self.samples, 1, scope.max_batch, "samples"),
            _within(self.version, 0, scope.max_version, "version"),
            _within(self.round, 0, scope.max_version, "round"),
            scope.incarnation_fault(self.incarnation),
            None
            if (self.policy is None) == (self.log_alpha is None)
            else "policy and log_alpha come together",
            *(_gradient(a, sizes[g], g) for g, a in parts.items() if a is not None),
            _array(self.batch_mean_std, (sizes["mean_std"],), F32, "batch_mean_std"),
            _known(self.stats, metrics.LEARNER_STATS, "stats"),
        )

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

    def fault(self, scope: Scope, groups: Collection[str] | None = None) -> str | None:
        """Why the run's owner could not have sent this: exactly `groups` (default: every
        group of the model), each of its size, at a version and incarnation it can reach."""
        shapes = _shapes(scope)
        if isinstance(shapes, str):
            return shapes
        expected = set(shapes.weights if groups is None else groups)
        if set(self.groups) != expected:
            return f"groups {sorted(self.groups)}, expected {sorted(expected)}"
        return _first(
            _within(self.version, 0, scope.max_version, "version"),
            scope.incarnation_fault(self.incarnation),
            *(_array(a, (shapes.weights[g],), F32, g) for g, a in self.groups.items()),
        )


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

    def fault(self, scope: Scope) -> str | None:
        return _first(
            _index(self.actor, scope.actors, "actor"),
            _within(self.length, 1, min(self.env_steps, scope.episode_steps), "length"),
            _one_of(self.outcome, metrics.OUTCOMES, "outcome"),
        )


@dataclass(frozen=True)
class EvalMessage:
    """An evaluation of the weights at `version`: the paper's mean of the best k of n returns."""

    version: int
    returns: tuple[float, ...]
    score: float
    outcomes: tuple[str, ...] = ()

    def fault(self, scope: Scope) -> str | None:
        """Why the run's evaluator could not have sent this: its number of episodes, each with
        a known outcome (or none), a score among the returns it averages."""
        n = len(self.returns)
        wrong = _first(
            _within(self.version, 0, scope.max_version, "version"),
            _within(n, scope.eval_episodes, scope.eval_episodes, "episodes"),
            _one_of(len(self.outcomes), (0, n), "outcomes"),
            *(_one_of(o, metrics.OUTCOMES, "outcome") for o in self.outcomes),
        )
        if wrong:
            return wrong
        slack = 1e-9 * max(abs(r) for r in self.returns)  # a mean's rounding
        return _within(self.score, min(self.returns) - slack, max(self.returns) + slack, "score")


@dataclass(frozen=True)
class BatchRequest:
    """A learner asks a buffer for a batch of this size."""

    batch_size: int

    def fault(self, scope: Scope) -> str | None:
        return _within(self.batch_size, 1, scope.max_batch, "batch_size")


@dataclass(frozen=True)
class BatchReply:
    """A buffer's answer: a batch, or None while it is too empty or the ratio says wait."""

    batch: Batch | None

    def fault(self, scope: Scope) -> str | None:
        """Why no buffer of the run could have sampled this batch (whether it is the size
        asked for is the learner's to say)."""
        if self.batch is None:
            return None
        shapes = _shapes(scope)
        if isinstance(shapes, str):
            return shapes
        b, n, obs = self.batch, _rows(self.batch.reward), shapes.obs_dim
        return _first(
            _within(n, 1, scope.max_batch, "batch"),
            _array(b.obs, (n, obs), F32, "obs"),
            _array(b.action, (n, shapes.act_dim), F32, "action"),
            _array(b.reward, (n,), F32, "reward"),
            _array(b.next_obs, (n, obs), F32, "next_obs"),
            _flags(b.terminated, n, F32, "terminated"),
        )


@dataclass(frozen=True)
class FlowMessage:
    """A buffer's replay-ratio state: how many more transitions it takes now before inserts
    would run ahead of sampling by more than the tolerance. Each actor may send a buffer its
    share of that credit and then waits for the next message, so that actors can run ahead of
    a slow (or starved) buffer by at most that credit; they start acting only once a buffer has
    said it listens."""

    buffer: int
    credit: int

    def fault(self, scope: Scope) -> str | None:
        return _first(
            _index(self.buffer, scope.buffers, "buffer"),
            _within(self.credit, 0, UNLIMITED_CREDIT, "credit"),
        )


@dataclass(frozen=True)
class GroupMessage:
    """The parameter owner's word on who reduces together (owner.combine allreduce): the
    learners `members` (rank = position) form group `generation` of owner life `incarnation`,
    meeting at the rendezvous store on loopback `port`."""

    incarnation: int
    generation: int
    members: tuple[int, ...]
    port: int

    def fault(self, scope: Scope) -> str | None:
        """Distinct learners of the run, learner 0 (who forms it) first; a port one can bind."""
        members = self.members
        return _first(
            scope.incarnation_fault(self.incarnation),
            _within(self.generation, 1, MAX_COUNT, "generation"),
            _within(len(members), 1, scope.learners, "members"),
            None if members[:1] == (0,) else "members do not start with learner 0",
            None if len(set(members)) == len(members) else "members repeat a learner",
            _first(*(_index(m, scope.learners, "member") for m in members)),
            _within(self.port, 0, 65535, "port"),
        )


@dataclass(frozen=True)
class ReadyMessage:
    """A learner outside any group, ready to join the next one (sent until it is in one)."""

    learner: int

    def fault(self, scope: Scope) -> str | None:
        return _within(self.learner, 1, scope.learners - 1, "learner")  # 0 forms the groups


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

    def fault(self, scope: Scope) -> str | None:
        """Why no process of the run could have sent this: a role and index of the topology,
        a state it reports, counts that are counts and versions it can reach."""
        role = _one_of(self.role, ROLES, "role")
        return role or _first(
            _index(self.index, scope.count(self.role), self.role),
            _one_of(self.state, HEARTBEAT_STATES, "state"),
            _within(self.pid, 1, math.inf, "pid"),
            _within(self.uptime_s, 0, math.inf, "uptime_s"),
            _within(self.restarts, 0, math.inf, "restarts"),
            *(_counter(name, value, scope) for name, value in self.counters.items()),
        )


@dataclass(frozen=True)
class Control:
    """A command from the launcher to every process of the run: `STOP` (interrupted, or a
    process told to leave), or `FINISH` (the budget is reached: the evaluator scores the
    newest policy before it leaves, as single mode's does)."""

    command: str

    @property
    def ends_run(self) -> bool:
        return self.command in (STOP, FINISH)

    def fault(self, scope: Scope) -> str | None:
        return _one_of(self.command, (STOP, FINISH), "command")


STOP, FINISH = "stop", "finish"
