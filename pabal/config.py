"""Typed training configuration: YAML in, validated frozen objects out.

Every model rejects unknown keys, so a typo fails loudly with the key path instead of being
ignored. Defaults are the paper's Table 2; values the paper does not give say where they come
from. `load_config` is the single entry point; `ConfigError` carries one printable line.
"""

from __future__ import annotations

import copy
import os
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pabal.inputs import InputError, read_text


class Strict(BaseModel):
    """Base for every config section: unknown keys are errors; objects are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class LrSchedule(Strict):
    """Cosine annealing from `start` to `end` over the run's update budget (Table 2)."""

    start: float = Field(gt=0)
    end: float = Field(ge=0)

    @model_validator(mode="after")
    def _end_not_above_start(self) -> LrSchedule:
        if self.end > self.start:
            raise ValueError(f"end ({self.end}) must not exceed start ({self.start})")
        return self


class EnvConfig(Strict):
    """Any gymnasium environment with Box observation and action spaces."""

    id: str = "Pendulum-v1"
    kwargs: dict[str, Any] = Field(default_factory=dict)
    # Extra kwargs for the evaluator's env only. Single-process mode runs two envs in one
    # process; the merge env needs {backend: traci} there, since libsumo allows one per process.
    eval_kwargs: dict[str, Any] = Field(default_factory=dict)
    # Table 2: max steps per episode. Applied as a TimeLimit (truncation, which bootstraps).
    max_episode_steps: int = Field(default=1000, ge=1)


class AlgoConfig(Strict):
    """DSAC hyperparameters; defaults from Table 2 of the paper unless noted."""

    name: Literal["dsac", "dsac-t"] = "dsac"
    hidden_layers: int = Field(default=5, ge=1, le=16)
    hidden_units: int = Field(default=256, ge=1)
    activation: Literal["gelu", "relu", "tanh", "elu", "silu"] = "gelu"
    adam_betas: tuple[float, float] = (0.9, 0.999)
    actor_lr: LrSchedule = LrSchedule(start=5e-5, end=5e-6)
    critic_lr: LrSchedule = LrSchedule(start=1e-4, end=1e-5)
    alpha_lr: LrSchedule = LrSchedule(start=5e-5, end=5e-6)
    gamma: float = Field(default=0.99, gt=0, le=1)
    tau: float = Field(default=0.001, gt=0, le=1)
    # Not in the paper: n-step returns (actors sum n rewards, the target bootstraps with
    # gamma^n). 1 is the paper's one-step target.
    n_step: int = Field(default=1, ge=1, le=100)
    # Update delay m: policy, alpha and target networks are updated every m iterations.
    delay: int = Field(default=2, ge=1)
    # Rewards are divided by this before learning. The paper's "reward scale 5" matches the
    # DSAC-v1 code's reward_scale=0.2 multiplier.
    reward_scale: float = Field(default=5.0, gt=0)
    # Not in the paper: 256 is DSAC-v1's batch size.
    batch_size: int = Field(default=256, ge=1)
    # Not in the paper: DSAC-v1's TD bound b = 10 (dsac only; dsac-t adapts it to 3 x mean std).
    td_bound: float = Field(default=10.0, gt=0)
    init_alpha: float = Field(default=1.0, gt=0)
    # Target entropy; None means -|A|.
    target_entropy: float | None = None
    # Floor of the critic's standard deviation, which keeps the loss's 1/sigma^2 finite. DSAC-v1
    # clamps log sigma at -0.1 (sigma >= 0.905); a floor of 0.1 let terminal transitions, whose
    # sigma collapses, weigh up to 100x more than the rest in the mean's 1/sigma^2 term.
    min_std: float = Field(default=0.9, gt=0)
    # bf16 autocast on the learner's forward passes (CPU AMX or CUDA); weights stay fp32.
    precision: Literal["fp32", "bf16"] = "fp32"


class BufferConfig(Strict):
    """Replay buffer and flow control."""

    # Not in the paper: DSAC-v1 keeps 500,000 transitions; this is the total over all buffers.
    capacity: int = Field(default=1_000_000, ge=1)
    # Learners wait until this many transitions are stored (DSAC-v1: 2,000).
    min_fill: int = Field(default=10_000, ge=1)
    # Actors' first warmup_steps env steps: uniform random actions ("uniform", as in SAC),
    # samples of the untrained policy ("policy", as DSAC-v1's and GOPS's samplers do: gentler
    # actions, on tasks where uniform ones end every episode within a few steps), or the
    # actions of a scripted `demonstrator` ("demonstrator": a warm start from a rule's driving).
    warmup_steps: int = Field(default=10_000, ge=0)
    warmup_actions: Literal["uniform", "policy", "demonstrator"] = "uniform"
    # "module:callable" returning an object with reset() and act(env, obs) -> action, e.g.
    # pabal.experiments.gap_acceptance:GapAcceptanceDemonstrator; only with "demonstrator".
    demonstrator: str | None = Field(default=None, pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
    # Sampled transitions per inserted transition (Reverb's SampleToInsertRatio); with batch
    # 256 and one update per env step this is 256. None disables the limiter.
    samples_per_insert: float | None = Field(default=256.0, gt=0)
    # How far (in sampled transitions) the ratio may drift before a side is blocked; split over
    # the buffers, each raised to room for two chunks in flight per actor (builder.shard_tolerance).
    ratio_tolerance: float = Field(default=25_600.0, gt=0)

    @model_validator(mode="after")
    def _demonstrator_iff_used(self) -> BufferConfig:
        wanted = self.warmup_actions == "demonstrator"
        if wanted and self.demonstrator is None:
            raise ValueError('warmup_actions "demonstrator" needs buffer.demonstrator')
        if not wanted and self.demonstrator is not None:
            raise ValueError(
                f'demonstrator is only used with warmup_actions "demonstrator" '
                f"(got {self.warmup_actions!r})"
            )
        return self


class ActorConfig(Strict):
    """How actors ship experience."""

    # Transitions per message to a buffer (an episode's end always flushes).
    chunk_size: int = Field(default=32, ge=1)


class LearnerConfig(Strict):
    """How learners pace themselves against the parameter owner."""

    # async only: gradients a learner computes on one weight version before it waits for newer
    # weights. Keeps learners from flooding a slower owner with gradients that would go stale.
    gradients_per_version: int = Field(default=1, ge=1)


class OwnerConfig(Strict):
    """How the parameter owner turns gradients into updates and broadcasts weights."""

    # "sync": update v is the sample-weighted mean of one batch's shares (each learner of the
    # round's group computes one share of algo.batch_size), applied as one Adam step: single
    # mode's update in any topology, up to the staleness rounds_in_flight allows. "async":
    # every gradient is one Adam step on arrival, computed on whatever version its learner
    # held (the paper's PABAL). "allreduce": the learners reduce the shares of each batch among
    # themselves (a ring all-reduce on their node) and each applies the same Adam step to its
    # own replica; the owner keeps versions, checkpoints and the actors' policy but sends and
    # receives no weights or gradients (pabal/roles/reducing.py). Every learner on the owner's
    # node.
    combine: Literal["sync", "async", "allreduce"] = "sync"
    # sync only (default 2): consecutive updates being computed at once. 1 is lockstep (each
    # share on the newest weights); k lets the next k - 1 rounds be computed while the owner
    # applies the current one, each share at most k - 1 versions stale (pabal/roles/rounds.py);
    # the learner in the owner's process always computes on the newest weights.
    rounds_in_flight: int | None = Field(default=None, ge=1)
    # sync only (default 1): learners sharing each round's batch. rounds_in_flight groups of
    # this many take the rounds in turn (more groups would add weight transfers, not
    # concurrency); learners beyond them are spares. topology.learners must be a multiple.
    # 1 keeps at most rounds_in_flight learners computing at once (a small machine); more
    # splits each batch (many cores).
    learners_per_round: int | None = Field(default=None, ge=1)
    # allreduce only (default: the owner's node's cores): learners that compute at once. The
    # others stand by and join when a member is lost: on 2 cores, 6 learners computing a sixth
    # of each batch each are slower than 2 computing half (docs/scaling.md).
    group_size: int | None = Field(default=None, ge=1)
    # async only: broadcast weights every k applied updates (sync sends every version).
    publish_interval: int = Field(default=1, ge=1)
    # async only (default 32): drop gradients computed on weights more than this many versions
    # old (counted). Under sync the bound is rounds_in_flight - 1.
    max_staleness: int | None = Field(default=None, ge=0)

    @model_validator(mode="before")
    @classmethod
    def _defaults_of_the_combine(cls, data: Any) -> Any:
        """Fill in the defaults of the keys the chosen combine uses (the resolved config shows
        them); the other combine's keys stay null."""
        if not isinstance(data, dict):
            return data
        combine = data.get("combine", "sync")
        own = COMBINE_KEYS.get(combine, {})  # a bad combine fails later
        data = {**data, **{k: v for k, v in own.items() if data.get(k) is None}}
        # Configs resolved before the combines had keys of their own carry the other's at its
        # default (max_staleness: 32 under sync); drop those so such runs still resume.
        for other, keys in COMBINE_KEYS.items():
            if other != combine:
                data = {k: v for k, v in data.items() if k not in keys or v != keys[k]}
        return data

    @model_validator(mode="after")
    def _keys_of_the_other_combine_are_unset(self) -> OwnerConfig:
        for other, keys in COMBINE_KEYS.items():
            for key in keys if other != self.combine else ():
                if getattr(self, key) is not None:
                    raise ValueError(
                        f"owner.{key} is for owner.combine {other}, not {self.combine}: remove it"
                    )
        return self


# The owner keys each combine uses, with their defaults.
COMBINE_KEYS: dict[str, dict[str, int]] = {
    "sync": {"rounds_in_flight": 2, "learners_per_round": 1},
    "async": {"max_staleness": 32},
    "allreduce": {"group_size": None},
}


class TopologyConfig(Strict):
    """Process counts of the PABAL architecture (Table 2: 6 actors, 4 buffers, 6 learners)."""

    actors: int = Field(default=6, ge=1)
    buffers: int = Field(default=4, ge=1)
    learners: int = Field(default=6, ge=1)


class EvalConfig(Strict):
    """Deterministic (mean-action) evaluation: the paper's best 3 of 5 every 20,000 updates."""

    interval_updates: int = Field(default=20_000, ge=1)
    episodes: int = Field(default=5, ge=1)
    best_of: int = Field(default=3, ge=1)
    # Every evaluation runs the scenes reset(seed=first_seed + i), i < episodes: one fixed
    # validation set, disjoint from `pabal eval`'s scenes (0 upwards, Table 3), so curves compare
    # like with like and a policy can be chosen on it without touching the test scenes.
    first_seed: int = Field(default=1_000_000, ge=0)
    # The validation success rate the run aims at: `pabal-monitor runs/<name>` says where the
    # run stands against it (reached when, or the best so far and the trend); null: none.
    target_success: float | None = Field(default=None, gt=0, le=1)

    @model_validator(mode="after")
    def _best_of_at_most_episodes(self) -> EvalConfig:
        if self.best_of > self.episodes:
            raise ValueError(f"best_of ({self.best_of}) exceeds episodes ({self.episodes})")
        return self


class BudgetConfig(Strict):
    """Training stops at whichever budget is reached first."""

    updates: int = Field(default=1_000_000, ge=1)
    env_steps: int | None = Field(default=None, ge=1)


class RunConfig(Strict):
    """Where the run writes and how it is seeded and placed."""

    name: str = Field(default="pabal", pattern=r"^[A-Za-z0-9._-]+$")
    dir: Path = Path("runs")
    seed: int = Field(default=0, ge=0)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    # Torch intra-op threads per process; 1 lets several roles share a machine's cores.
    threads: int = Field(default=1, ge=1)
    checkpoint_interval_updates: int = Field(default=10_000, ge=1)
    log_interval_updates: int = Field(default=1_000, ge=1)
    # Checkpoints kept on disk, newest first.
    keep_checkpoints: int = Field(default=3, ge=1)
    progress: bool = True


ROLES = ("owner", "evaluator", "buffer", "learner", "actor")
ROLE_SPEC = re.compile(r"^(owner|evaluator|buffer|learner|actor)(?::(\*|\d+(?:-\d+)?))?$")


ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9.-]+):\d{1,5}$")


class NodeConfig(Strict):
    """One machine and the processes it runs, e.g. roles: [owner, "buffer:*", "actor:0-2"]."""

    name: str = Field(pattern=r"^[A-Za-z0-9._-]+$")
    roles: list[str] = Field(min_length=1)

    @model_validator(mode="after")
    def _roles_parse(self) -> NodeConfig:
        for spec in self.roles:
            if not ROLE_SPEC.match(spec):
                raise ValueError(
                    f"role {spec!r}: expected one of {', '.join(ROLES)}, optionally with "
                    ":N, :N-M or :*"
                )
        return self


class TlsConfig(Strict):
    """Mutual TLS between every process and the router (certificates: deploy/make-certs.sh).

    With `{role}` in `cert` and `key` each process presents its own identity's certificate
    (owner, learner, ..., launcher, monitor, router) and the router allows each only its own
    channels (`pabal.transport.acl`); without it every process presents the same one."""

    ca: Path
    cert: Path
    key: Path

    @model_validator(mode="after")
    def _both_or_neither_per_role(self) -> TlsConfig:
        if ("{role}" in str(self.cert)) != ("{role}" in str(self.key)):
            raise ValueError("cert and key must both name {role}, or neither")
        return self

    @property
    def per_role(self) -> bool:
        return "{role}" in str(self.cert)

    def files(self, identity: str) -> tuple[Path, Path]:
        """The certificate and key that `identity` presents."""
        return (
            Path(str(self.cert).replace("{role}", identity)),
            Path(str(self.key).replace("{role}", identity)),
        )


class ClusterConfig(Strict):
    """Where processes run and how they find each other (cluster mode)."""

    nodes: list[NodeConfig] = Field(
        default_factory=lambda: [
            NodeConfig(
                name="local", roles=["owner", "evaluator", "buffer:*", "learner:*", "actor:*"]
            )
        ],
        min_length=1,
    )
    # The node whose launcher runs the Zenoh router, records metrics and decides when to stop.
    router_node: str | None = None
    # The router listens here; loopback unless you name other interfaces.
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"], min_length=1)
    # What processes connect to; defaults to `listen` (set it when the router listens on 0.0.0.0).
    connect: list[str] | None = None
    tls: TlsConfig | None = None
    max_restarts: int = Field(default=5, ge=0)
    restart_backoff_s: float = Field(default=1.0, gt=0)
    # A process silent this long (heartbeats come every second) is shown dead by pabal-monitor
    # and killed and restarted by its launcher; while it builds its roles it has
    # `startup_timeout_s` (a new interpreter importing torch and starting SUMO on a loaded node).
    heartbeat_timeout_s: float = Field(default=5.0, ge=2.0)
    # Start workers as forks of a server that has imported torch and the runtime (a restart
    # then takes a fork, not a new interpreter's 2-3 s of imports); false: a new interpreter.
    fork_workers: bool = True
    startup_timeout_s: float = Field(default=120.0, gt=0)
    shutdown_timeout_s: float = Field(default=30.0, gt=0)
    # A run whose env steps, buffer inserts, gradients or updates stop advancing this long while
    # every process heartbeats is stalled (`pabal.runtime.liveness.Progress`): the launcher
    # records where it likely stopped, pabal-monitor shows it in red, and then, by `on_stall`,
    # the launcher only warns, or also restarts the processes of the roles on either side of
    # that place (as crashed ones are: with the backoff, within max_restarts).
    stall_timeout_s: float = Field(default=20.0, ge=2.0)
    on_stall: Literal["warn", "restart"] = "warn"

    @model_validator(mode="after")
    def _endpoints_parse(self) -> ClusterConfig:
        for field in ("listen", "connect"):
            for endpoint in getattr(self, field) or ():
                if not ENDPOINT.match(endpoint):
                    raise ValueError(
                        f"cluster.{field}: {endpoint!r} is not a Zenoh endpoint like "
                        "tcp/127.0.0.1:7447 or tls/host:7447"
                    )
        return self

    @property
    def leader(self) -> str:
        return self.router_node or self.nodes[0].name

    @property
    def endpoints(self) -> list[str]:
        return self.connect or self.listen


class TrainConfig(Strict):
    """The whole training configuration."""

    mode: Literal["single", "cluster"] = "single"
    run: RunConfig = RunConfig()
    env: EnvConfig = EnvConfig()
    algo: AlgoConfig = AlgoConfig()
    buffer: BufferConfig = BufferConfig()
    actor: ActorConfig = ActorConfig()
    learner: LearnerConfig = LearnerConfig()
    owner: OwnerConfig = OwnerConfig()
    topology: TopologyConfig = TopologyConfig()
    eval: EvalConfig = EvalConfig()
    budget: BudgetConfig = BudgetConfig()
    cluster: ClusterConfig = ClusterConfig()

    @model_validator(mode="after")
    def _placement_is_complete(self) -> TrainConfig:
        placement(self)  # raises ValueError naming the problem
        return self

    @model_validator(mode="after")
    def _pacing_fits_the_topology(self) -> TrainConfig:
        """sync needs a broadcast per version and a share of the batch per learner; in async a
        learner waits for new weights after `gradients_per_version` gradients, so if all the
        learners together send fewer than `publish_interval` per broadcast they wait for
        weights that are never sent (only a 1 s pacing timeout moves them on)."""
        if self.mode != "cluster":
            return self
        learners, per_version = self.topology.learners, self.learner.gradients_per_version
        interval = self.owner.publish_interval
        if self.owner.combine == "allreduce":
            _check_allreduce(self)
            return self
        if self.owner.combine == "sync":
            if interval != 1 or per_version != 1:
                raise ValueError(
                    f"owner.publish_interval ({interval}) and learner.gradients_per_version "
                    f"({per_version}) must be 1 with owner.combine sync (it publishes every "
                    "version and takes one share from each learner): set them to 1, or "
                    "owner.combine to async"
                )
            per_round = self.owner.learners_per_round or 1
            if learners % per_round:
                raise ValueError(
                    f"topology.learners ({learners}) is not a multiple of "
                    f"owner.learners_per_round ({per_round}): set owner.learners_per_round to a "
                    f"divisor of {learners}"
                )
            if self.algo.batch_size < per_round:
                raise ValueError(
                    f"algo.batch_size ({self.algo.batch_size}) is smaller than "
                    f"owner.learners_per_round ({per_round}): each of those learners computes "
                    "a share of the batch; raise algo.batch_size or lower learners_per_round"
                )
            return self
        sent = learners * per_version
        if interval > sent:
            raise ValueError(
                f"owner.publish_interval ({interval}) exceeds the gradients the learners send "
                f"per broadcast (topology.learners {learners} x learner.gradients_per_version "
                f"{per_version} = {sent}): set owner.publish_interval to {sent} or less, or "
                f"learner.gradients_per_version to {-(-interval // learners)}"
            )
        return self


def _check_allreduce(cfg: TrainConfig) -> None:
    """The collective binds to loopback (no port leaves the node), so every learner runs on the
    owner's node, learner 0 in the owner's process."""
    learners = cfg.topology.learners
    if cfg.owner.publish_interval != 1 or cfg.learner.gradients_per_version != 1:
        raise ValueError(
            "owner.publish_interval and learner.gradients_per_version are for owner.combine "
            "async: remove them with owner.combine allreduce"
        )
    if cfg.algo.batch_size < learners:
        raise ValueError(
            f"algo.batch_size ({cfg.algo.batch_size}) is smaller than topology.learners "
            f"({learners}): each learner computes a share of the batch"
        )
    plan = placement(cfg)
    node = next(n for n, procs in plan.items() if ("owner", 0) in procs)
    away = [f"learner:{i}" for i in range(learners) if ("learner", i) not in plan[node]]
    if away:
        raise ValueError(
            f"cluster.nodes: owner.combine allreduce reduces on the owner's node ({node}), but "
            f"{', '.join(away[:4])} run elsewhere: place every learner on {node}, or use "
            "owner.combine sync across nodes"
        )


def group_size(cfg: TrainConfig) -> int:
    """owner.combine allreduce: how many learners compute at once on this node."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return min(cfg.topology.learners, cfg.owner.group_size or cores or 1)


def batch_shares(batch_size: int, learners: int) -> list[int]:
    """Each learner's share of one update's batch under owner.combine sync (sizes differ by at
    most one and sum to batch_size)."""
    base, extra = divmod(batch_size, learners)
    return [base + (1 if i < extra else 0) for i in range(learners)]


def buffer_min_fill(cfg: TrainConfig) -> int:
    """What each buffer holds before learners sample it: its share of buffer.min_fill."""
    return max(cfg.buffer.min_fill // cfg.topology.buffers, 1)


def role_counts(cfg: TrainConfig) -> dict[str, int]:
    t = cfg.topology
    return {
        "owner": 1,
        "evaluator": 1,
        "buffer": t.buffers,
        "learner": t.learners,
        "actor": t.actors,
    }


def placement(cfg: TrainConfig) -> dict[str, list[tuple[str, int]]]:
    """node name -> [(role, index)]; every process of the topology placed exactly once."""
    counts = role_counts(cfg)
    seen: dict[tuple[str, int], str] = {}
    plan: dict[str, list[tuple[str, int]]] = {}
    names = [n.name for n in cfg.cluster.nodes]
    if len(set(names)) != len(names):
        raise ValueError(f"cluster.nodes: duplicate node names in {names}")
    if cfg.cluster.router_node is not None and cfg.cluster.router_node not in names:
        raise ValueError(f"cluster.router_node: {cfg.cluster.router_node!r} is not a node")
    for node in cfg.cluster.nodes:
        plan[node.name] = []
        for spec in node.roles:
            for proc in _expand(spec, counts):
                if proc in seen:
                    raise ValueError(
                        f"cluster.nodes: {proc[0]}:{proc[1]} placed on both "
                        f"{seen[proc]} and {node.name}"
                    )
                seen[proc] = node.name
                plan[node.name].append(proc)
    missing = [f"{r}:{i}" for r, n in counts.items() for i in range(n) if (r, i) not in seen]
    if missing:
        raise ValueError(f"cluster.nodes: no node runs {', '.join(missing[:6])}")
    return plan


# The role instance that runs inside the parameter owner's process when placed on its node.
OWNERS_LEARNER = ("learner", 0)


def processes(placed: list[tuple[str, int]]) -> list[list[tuple[str, int]]]:
    """A node's roles grouped into processes, each led by its first role: one process each,
    except that learner 0 runs in the owner's process when the node runs both. It then computes on
    the owner's model: its gradients and the weights it computes on never cross a process."""
    hosted = ("owner", 0) in placed and OWNERS_LEARNER in placed
    return [
        [proc, OWNERS_LEARNER] if hosted and proc == ("owner", 0) else [proc]
        for proc in placed
        if not (hosted and proc == OWNERS_LEARNER)
    ]


def _expand(spec: str, counts: dict[str, int]) -> list[tuple[str, int]]:
    match = ROLE_SPEC.match(spec)
    assert match is not None  # checked by NodeConfig
    role, sel = match.group(1), match.group(2)
    n = counts[role]
    if sel is None or sel == "*":
        return [(role, i) for i in range(n)]
    lo, _, hi = sel.partition("-")
    first, last = int(lo), int(hi or lo)
    if first > last or last >= n:
        raise ValueError(f"cluster.nodes: {spec!r} is outside {role} 0-{n - 1}")
    return [(role, i) for i in range(first, last + 1)]


class ConfigError(InputError):
    """A configuration problem, printable as one line: source, key path, what was expected."""


def load_config(path: str | Path | None = None, overrides: list[str] = ()) -> TrainConfig:
    """Read a YAML file (or the defaults when path is None), apply `--set` overrides, validate.

    An error names where the offending value came from: the `--set` that set the key (or, for
    an error of no one key, `--set` when the file alone is valid), otherwise the file."""
    source = str(path) if path is not None else "<defaults>"
    read = _read_yaml(Path(path)) if path is not None else {}
    data = copy.deepcopy(read)
    for item in overrides:
        _apply_override(data, item, source)
    try:
        return TrainConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{_blamed(exc, read, overrides, source)}: {_first_error(exc)}") from None


def validate_config(data: dict[str, Any], source: str = "<config>") -> TrainConfig:
    """Validate a plain mapping; raise ConfigError naming the first offending key."""
    try:
        return TrainConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_first_error(exc)}") from None


def _blamed(exc: ValidationError, read: dict[str, Any], overrides: list[str], source: str) -> str:
    """Where the first error's value came from: `--set KEY=VALUE` or the file."""
    loc = tuple(str(p) for p in exc.errors()[0]["loc"])
    for item in reversed(overrides):  # the last --set of a key is the one that counts
        key = tuple(item.partition("=")[0].split("."))
        if loc and (key[: len(loc)] == loc or loc[: len(key)] == key):
            return f"--set {item}"
    if overrides and not loc:
        try:
            TrainConfig.model_validate(read)
        except ValidationError:
            return source
        return "--set"
    return source


def dump_config(config: TrainConfig) -> str:
    """The resolved config as YAML, suitable for `load_config` (saved in every run directory)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = read_text(path)
    except InputError as exc:
        raise ConfigError(str(exc)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError(f"{path}: invalid YAML{where}: {problem}") from None
    if data is None:  # an empty file (or only comments) is almost surely a mistake
        raise ConfigError(f"{path}: empty config; write {{}} in it to train with all defaults")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _apply_override(data: dict[str, Any], item: str, source: str) -> None:
    """Apply one `dotted.key=value`; the value is parsed as YAML (so 1e-4, true, [1, 2] work)."""
    key, sep, raw = item.partition("=")
    if not sep or not key:
        raise ConfigError(f"--set {item}: expected dotted.key=value")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ConfigError(f"--set {item}: value is not valid YAML") from None
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {item}: {part} is not a section in {source}")
        node = child
    node[parts[-1]] = value


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "<top>"
    if err["type"] == "extra_forbidden":
        return f"{loc}: unknown key"
    if err["type"] == "value_error":  # our own validators name the field in the message
        reason = str(err.get("ctx", {}).get("error", err["msg"]))
        return reason if loc == "<top>" else f"{loc}: {reason}"
    got = err.get("input")
    shown = repr(got) if not isinstance(got, dict) else "a mapping"
    if len(shown) > 60:
        shown = shown[:57] + "..."
    return f"{loc}: {err['msg'].lower()} (got {shown})"
