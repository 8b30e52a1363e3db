"""Typed training configuration: YAML in, validated frozen objects out.

Every model rejects unknown keys, so a typo fails loudly with the key path instead of being
ignored. Defaults are the paper's Table 2; values the paper does not give say where they come
from. `load_config` is the single entry point; `ConfigError` carries one printable line.
Every field says what it means in its `description`; docs/configuration.md is rendered from
them (`python -m pabal.config_reference --write`).
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pabal.inputs import InputError, read_text


class Strict(BaseModel):
    """Base for every config section: unknown keys are errors; objects are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class LrSchedule(Strict):
    """A learning rate: cosine annealing from `start` to `end` over the run's update budget
    (Table 2)."""

    start: float = Field(gt=0, description="the rate at update 0")
    end: float = Field(ge=0, description="the rate at `budget.updates`; at most `start`")

    @model_validator(mode="after")
    def _end_not_above_start(self) -> LrSchedule:
        if self.end > self.start:
            raise ValueError(f"end ({self.end}) must not exceed start ({self.start})")
        return self


class EnvConfig(Strict):
    """The environment: any gymnasium environment with Box observation and action spaces."""

    id: str = Field(
        default="Pendulum-v1",
        description="a gymnasium id with flat Box spaces, e.g. `pabal/OnRampMerge-v0`",
    )
    kwargs: dict[str, Any] = Field(default_factory=dict, description="passed to `gymnasium.make`")
    eval_kwargs: dict[str, Any] = Field(
        default_factory=dict,
        description="added for the evaluator's env only: single-process mode runs two envs in "
        "one process, and libsumo allows one per process, so the merge configs set "
        "`{backend: traci}` here",
    )
    max_episode_steps: int = Field(
        default=1000,
        ge=1,
        description="Table 2's steps per episode, applied as a TimeLimit: a truncation, so the "
        "target bootstraps",
    )


class AlgoConfig(Strict):
    """DSAC hyperparameters; defaults from Table 2 of the paper unless noted."""

    name: Literal["dsac", "dsac-t"] = Field(
        default="dsac",
        description="`dsac` (DSAC-v1) or `dsac-t` (twin distributions, expected-value "
        "substitution, adaptive bound)",
    )
    hidden_layers: int = Field(
        default=5, ge=1, le=16, description="hidden layers of the value and policy MLPs"
    )
    hidden_units: int = Field(default=256, ge=1, description="units per hidden layer")
    activation: Literal["gelu", "relu", "tanh", "elu", "silu"] = Field(
        default="gelu", description="the hidden layers' activation"
    )
    adam_betas: tuple[float, float] = Field(default=(0.9, 0.999), description="Adam's betas")
    actor_lr: LrSchedule = Field(
        default=LrSchedule(start=5e-5, end=5e-6),
        description="the policy's learning rate (`start` → `end`, cosine over `budget.updates`)",
    )
    critic_lr: LrSchedule = Field(
        default=LrSchedule(start=1e-4, end=1e-5),
        description="the value distribution's learning rate (`start` → `end`, cosine)",
    )
    alpha_lr: LrSchedule = Field(
        default=LrSchedule(start=5e-5, end=5e-6),
        description="the entropy temperature α's learning rate (`start` → `end`, cosine)",
    )
    gamma: float = Field(default=0.99, gt=0, le=1, description="discount γ")
    tau: float = Field(default=0.001, gt=0, le=1, description="the target networks' rate τ")
    n_step: int = Field(
        default=1,
        ge=1,
        le=100,
        description="not in the paper: n-step returns (actors sum n rewards; the target "
        "bootstraps with γⁿ); 1 is the paper's one-step target",
    )
    delay: int = Field(
        default=2,
        ge=1,
        description="update delay m: the policy, α and the target networks are updated every "
        "m updates",
    )
    reward_scale: float = Field(
        default=5.0,
        gt=0,
        description="rewards are divided by this before learning (the paper's reward scale 5 "
        "is DSAC-v1's reward_scale 0.2 multiplier)",
    )
    batch_size: int = Field(
        default=256, ge=1, description="transitions per update; not in the paper: DSAC-v1's"
    )
    td_bound: float = Field(
        default=10.0,
        gt=0,
        description="not in the paper: DSAC-v1's TD clipping bound b (dsac only; dsac-t adapts "
        "it to 3 × the mean σ)",
    )
    init_alpha: float = Field(default=1.0, gt=0, description="the initial α")
    target_entropy: float | None = Field(
        default=None, description="the target entropy; `null` means −|A|"
    )
    min_std: float = Field(
        default=0.9,
        gt=0,
        description="floor of the return distribution's σ, which keeps the loss's 1/σ² finite "
        "(DSAC-v1 clamps log σ at -0.1, σ ≥ 0.905); a floor of 0.1 let terminal transitions, "
        "whose σ collapses, weigh up to 100× more than the rest in the mean's 1/σ² term",
    )
    precision: Literal["fp32", "bf16"] = Field(
        default="fp32",
        description="`fp32`, or `bf16` autocast on the learner's forward passes (CPU AMX or "
        "AVX512-BF16, or CUDA; a CPU without them emulates bf16 an order of magnitude slower, "
        "and the learner warns); the weights stay fp32",
    )


class BufferConfig(Strict):
    """Replay buffer and flow control."""

    capacity: int = Field(
        default=1_000_000,
        ge=1,
        description="transitions, summed over all buffers (not in the paper; DSAC-v1 keeps "
        "500,000)",
    )
    min_fill: int = Field(
        default=10_000,
        ge=1,
        description="learners wait until this many transitions are stored, summed over all "
        "buffers (DSAC-v1: 2,000)",
    )
    warmup_steps: int = Field(
        default=10_000,
        ge=0,
        description="env steps of warm-up actions first, summed over actors",
    )
    warmup_actions: Literal["uniform", "policy", "demonstrator"] = Field(
        default="uniform",
        description="the warm-up's actions: `uniform` random (as in SAC); `policy`: samples of "
        "the untrained policy (as DSAC-v1's and GOPS's samplers take: gentler, for tasks where "
        "uniform actions end every episode within a few steps; the merge configs use it); "
        "`demonstrator`: the actions of `demonstrator` (a warm start from a rule's driving)",
    )
    demonstrator: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$",
        description="`module:callable` returning an object with `reset()` and "
        "`act(env, obs) -> action`, e.g. "
        "`pabal.experiments.gap_acceptance:GapAcceptanceDemonstrator`; only with "
        "`warmup_actions: demonstrator`",
    )
    samples_per_insert: float | None = Field(
        default=256.0,
        gt=0,
        description="the replay ratio: transitions sampled per transition inserted (Reverb's "
        "SampleToInsertRatio; 256 is one update per env step at batch 256); `null` turns the "
        "limiter off",
    )
    save_interval_s: float | None = Field(
        default=300.0,
        gt=0,
        description="seconds between saves of each buffer's transitions to "
        "`replay/buffer-<i>.pt` in its node's run directory (and on every stop), which a "
        "restarted buffer process or a resumed run reads back instead of refilling from "
        "nothing (`pabal/runtime/replay_store.py`); `null`: never saved",
    )
    ratio_tolerance: float = Field(
        default=25_600.0,
        gt=0,
        description="how far (in sampled transitions) the ratio may drift before sampling (or, "
        "in a cluster, acting) waits; split over the buffers, each raised to room for two "
        "chunks in flight per actor (`builder.shard_tolerance`)",
    )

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

    chunk_size: int = Field(
        default=32,
        ge=1,
        description="transitions per message to a buffer (an episode's end always flushes)",
    )


class LearnerConfig(Strict):
    """How learners pace themselves against the parameter owner."""

    gradients_per_version: int = Field(
        default=1,
        ge=1,
        description="async only: gradients a learner computes on one weight version before it "
        "waits for newer weights, so that learners do not flood a slower owner with gradients "
        "that would go stale",
    )


class OwnerConfig(Strict):
    """How the parameter owner turns gradients into updates and broadcasts weights.

    Each combine has keys of its own: the resolved config shows the active combine's keys and
    null for the others'; setting another combine's key to anything but its default is an error
    (at its default it is dropped, so configs saved by earlier versions still resume). A cluster
    file whose pacing cannot work (sync with a publish interval or `gradients_per_version` above
    1, `learners_per_round` not dividing the learners or above the batch size, or async learners
    sending fewer gradients per broadcast than the interval) is refused with one line naming the
    fix."""

    combine: Literal["sync", "async", "allreduce"] = Field(
        default="sync",
        description="`sync`: update v is the sample-weighted mean of one batch's shares (each "
        "learner of the round's group computes one share of `algo.batch_size`), applied as one "
        "Adam step: single mode's update in any topology, up to the staleness "
        "`rounds_in_flight` allows. `async`: every gradient is one Adam step on arrival, "
        "computed on whatever version its learner held (the paper's PABAL). `allreduce`: the "
        "learners reduce each batch's shares among themselves (a ring all-reduce on their "
        "node) and each applies the same Adam step to its own replica; the owner keeps "
        "versions, checkpoints and the actors' policy but sends and receives no weights or "
        "gradients (`pabal/roles/reducing.py`, docs/scaling.md). Every learner on the owner's "
        "node",
    )
    rounds_in_flight: int | None = Field(
        default=None,
        ge=1,
        description="sync only (default 2): consecutive updates computed at once. `1` is "
        "lockstep (each share on the newest weights); k lets the next k − 1 rounds be computed "
        "while the owner applies the current one, each share at most k − 1 versions stale "
        "(`pabal/roles/rounds.py`); the learner in the owner's process always computes on the "
        "newest weights",
    )
    learners_per_round: int | None = Field(
        default=None,
        ge=1,
        description="sync only (default 1): learners sharing each round's batch, a divisor of "
        "`topology.learners`. `rounds_in_flight` groups of this many take the rounds in turn "
        "(more groups would add weight transfers, not concurrency); the learners beyond them "
        "are spares. 1 keeps at most `rounds_in_flight` learners computing at once (a small "
        "machine); more splits each batch (many cores)",
    )
    group_size: int | None = Field(
        default=None,
        ge=1,
        description="allreduce only (default: the owner's node's cores): learners that compute "
        "at once; the others stand by and take a lost member's place. On 2 cores, 6 learners "
        "computing a sixth of each batch each are slower than 2 computing half "
        "(docs/scaling.md)",
    )
    publish_interval: int = Field(
        default=1,
        ge=1,
        description="async only: weights are broadcast every this many applied updates (sync "
        "sends every version)",
    )
    max_staleness: int | None = Field(
        default=None,
        ge=0,
        description="async only (default 32): gradients computed on weights more than this many "
        "versions old are dropped (and counted); under sync the bound is `rounds_in_flight` − 1",
    )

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
COMBINE_KEYS: dict[str, dict[str, int | None]] = {
    "sync": {"rounds_in_flight": 2, "learners_per_round": 1},
    "async": {"max_staleness": 32},
    "allreduce": {"group_size": None},
}


class TopologyConfig(Strict):
    """Process counts of the PABAL architecture (Table 2: 6 actors, 4 buffers, 6 learners)."""

    actors: int = Field(default=6, ge=1, description="actor processes, each stepping its own env")
    buffers: int = Field(
        default=4, ge=1, description="replay buffer processes, each holding a shard"
    )
    learners: int = Field(default=6, ge=1, description="learner processes")


class EvalConfig(Strict):
    """Deterministic (mean-action) evaluation: the paper's best 3 of 5 every 20,000 updates."""

    interval_updates: int = Field(default=20_000, ge=1, description="updates between evaluations")
    episodes: int = Field(
        default=5,
        ge=1,
        description="mean-action episodes per evaluation; the outcome rates (success, "
        "collision, lane end, off road, timeout) are over all of them",
    )
    best_of: int = Field(
        default=3,
        ge=1,
        description="the score is the mean return of the best this many of the episodes (the "
        "paper's best 3 of 5)",
    )
    first_seed: int = Field(
        default=1_000_000,
        ge=0,
        description="every evaluation runs the scenes `reset(seed=first_seed + i)`, i < "
        "`episodes`: one fixed validation set, disjoint from `pabal eval`'s scenes (0 up, "
        "Table 3), so curves compare like with like and a policy can be chosen on it without "
        "touching the test scenes",
    )
    target_success: float | None = Field(
        default=None,
        gt=0,
        le=1,
        description="the validation success rate the run aims at: `pabal-monitor runs/<name>` "
        "gives a one-line verdict against it (reached when, or the best so far and the trend "
        "of the last three evaluations); `null`: none",
    )

    @model_validator(mode="after")
    def _best_of_at_most_episodes(self) -> EvalConfig:
        if self.best_of > self.episodes:
            raise ValueError(f"best_of ({self.best_of}) exceeds episodes ({self.episodes})")
        return self


class BudgetConfig(Strict):
    """Training stops at whichever budget is reached first."""

    updates: int = Field(default=1_000_000, ge=1, description="updates to train")
    env_steps: int | None = Field(
        default=None, ge=1, description="env steps to train, over all actors; `null`: no limit"
    )


class RunConfig(Strict):
    """Where the run writes and how it is seeded and placed."""

    name: str = Field(
        default="pabal",
        pattern=r"^[A-Za-z0-9._-]+$",
        description="the run directory's name and the run id on the wire (`pabal/<name>/...`)",
    )
    dir: Path = Field(default=Path("runs"), description="the parent of run directories")
    seed: int = Field(
        default=0, ge=0, description="seeds every role (each role derives its own stream)"
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        default="auto",
        description="where learners and the parameter owner compute (`auto`: CUDA when torch "
        "sees a device); actors always run on the CPU",
    )
    threads: int = Field(
        default=1,
        ge=1,
        description="torch intra-op threads per process; 1 lets several roles share a "
        "machine's cores",
    )
    checkpoint_interval_updates: int = Field(
        default=10_000, ge=1, description="updates between checkpoints"
    )
    log_interval_updates: int = Field(
        default=1_000, ge=1, description="updates between learner metric rows"
    )
    keep_checkpoints: int = Field(
        default=3, ge=1, description="checkpoints kept on disk, newest first"
    )
    progress: bool = Field(
        default=True, description="a progress bar on a terminal, a line every 30 s otherwise"
    )


ROLES = ("owner", "evaluator", "buffer", "learner", "actor")
ROLE_SPEC = re.compile(r"^(owner|evaluator|buffer|learner|actor)(?::(\*|\d+(?:-\d+)?))?$")


ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9.-]+):\d{1,5}$")


class NodeConfig(Strict):
    """One machine and the processes it runs, e.g. roles: [owner, "buffer:*", "actor:0-2"]."""

    name: str = Field(
        pattern=r"^[A-Za-z0-9._-]+$",
        description="the node's name, as `pabal-launch CONFIG --node NAME` takes it",
    )
    roles: list[str] = Field(
        min_length=1,
        description="the processes it runs: `owner`, `evaluator`, `buffer`, `learner` or "
        "`actor` (all of that role), each optionally with `:N`, `:N-M` or `:*`",
    )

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

    ca: Path = Field(description="the certificate authority that signs every peer's certificate")
    cert: Path = Field(
        description="the certificate a process presents; `{role}` in it stands for the "
        "process's identity"
    )
    key: Path = Field(description="its private key; `{role}` in both `cert` and `key`, or neither")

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
        description="the machines and the processes each runs, `[{name, roles}]`, e.g. roles "
        '`[owner, "buffer:*", "actor:0-2"]`; every process of the topology placed exactly once',
    )
    router_node: str | None = Field(
        default=None,
        description="the node whose launcher runs the Zenoh router, records metrics and ends "
        "the run at the budget; `null`: the first node",
    )
    listen: list[str] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"],
        min_length=1,
        description="the router's endpoints; loopback unless you name other interfaces",
    )
    connect: list[str] | None = Field(
        default=None,
        description="what every process connects to; `null`: `listen` (set it when the router "
        "listens on 0.0.0.0)",
    )
    tls: TlsConfig | None = Field(
        default=None,
        description="`{ca, cert, key}` for mutual TLS; `{role}` in `cert` and `key` gives each "
        "process its identity's certificate and turns on per-role access control "
        "(deploy/README.md); `null`: no TLS",
    )
    max_restarts: int = Field(
        default=5,
        ge=0,
        description="restarts of a process in a row (each within 60 s of its last start) "
        "before the run gives up",
    )
    restart_backoff_s: float = Field(
        default=1.0,
        gt=0,
        description="the wait before a restart; it doubles up to 30 s and resets after a "
        "healthy minute",
    )
    heartbeat_timeout_s: float = Field(
        default=5.0,
        ge=2.0,
        description="a process silent this long (heartbeats come every second; at least 2 s) is "
        "shown dead by `pabal-monitor` and killed and restarted by its launcher, like a crashed "
        "one",
    )
    fork_workers: bool = Field(
        default=True,
        description="start workers as forks of a server that has imported torch and the "
        "runtime (a restart then takes a fork, under a second, not a new interpreter's 2-3 s "
        "of imports); `false`: a new interpreter each",
    )
    startup_timeout_s: float = Field(
        default=120.0,
        gt=0,
        description="the heartbeat timeout while a process builds its roles (a new interpreter "
        "importing torch and starting SUMO on a loaded node)",
    )
    shutdown_timeout_s: float = Field(
        default=30.0, gt=0, description="the orderly stop's limit per stage before SIGKILL"
    )
    stall_timeout_s: float = Field(
        default=20.0,
        ge=2.0,
        description="a run whose env steps, buffer inserts, gradients or updates stop advancing "
        "this long (at least 2 s) while every process heartbeats is stalled "
        "(`pabal.runtime.liveness.Progress`): `stalled` in events.jsonl and train.log names "
        "what stopped and the likely "
        'place (e.g. "actors step, buffers receive nothing"), and `pabal-monitor` shows it '
        "in red",
    )
    on_stall: Literal["warn", "restart"] = Field(
        default="warn",
        description="after recording a stall, `warn`: nothing more; `restart`: the launcher "
        "also restarts the processes of the roles on either side of that place, as crashed "
        "ones (with the backoff; a stall that restarts do not mend ends the run once "
        "`max_restarts` is spent)",
    )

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

    mode: Literal["single", "cluster"] = Field(
        default="single",
        description="`single`: every role in one process; `cluster`: each role its own OS "
        "process, placed by `cluster.nodes`",
    )
    run: RunConfig = Field(default=RunConfig(), description="the run directory, seed, device")
    env: EnvConfig = Field(default=EnvConfig(), description="the environment")
    algo: AlgoConfig = Field(default=AlgoConfig(), description="DSAC's hyperparameters")
    buffer: BufferConfig = Field(default=BufferConfig(), description="replay and flow control")
    actor: ActorConfig = Field(default=ActorConfig(), description="how actors ship experience")
    learner: LearnerConfig = Field(default=LearnerConfig(), description="learners' pacing")
    owner: OwnerConfig = Field(
        default=OwnerConfig(), description="how gradients become updates (`combine`)"
    )
    topology: TopologyConfig = Field(default=TopologyConfig(), description="process counts")
    eval: EvalConfig = Field(default=EvalConfig(), description="the evaluator's validation")
    budget: BudgetConfig = Field(default=BudgetConfig(), description="when training stops")
    cluster: ClusterConfig = Field(
        default=ClusterConfig(), description="nodes, router, TLS, restarts (cluster mode)"
    )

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


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> TrainConfig:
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


def _blamed(
    exc: ValidationError, read: dict[str, Any], overrides: Sequence[str], source: str
) -> str:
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
