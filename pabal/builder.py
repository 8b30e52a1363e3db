"""Builds environments, the model and every role from a config.

The drivers call these, in a cluster's processes and in single mode alike, so a role is the
same object wherever it runs.
"""

from __future__ import annotations

import importlib
import warnings
from pathlib import Path
from typing import cast

import gymnasium as gym
import numpy as np
import torch

from pabal.algo.dsac import DSACModel, DSACOptimizer
from pabal.algo.networks import TanhGaussianPolicy
from pabal.config import ConfigError, EnvConfig, TrainConfig, batch_shares, buffer_min_fill
from pabal.messages import Scope, Shapes
from pabal.replay import ReplayBuffer
from pabal.roles.actor import ActorRole, Demonstrator
from pabal.roles.batches import BatchSource
from pabal.roles.buffer import BufferRole, SampleToInsertRatio
from pabal.roles.evaluator import EvaluatorRole
from pabal.roles.learner import LearnerRole
from pabal.roles.parameter_owner import ParameterOwnerRole
from pabal.roles.reducing import GroupCoordinator, ReducingLearnerRole
from pabal.roles.rounds import round_plan
from pabal.runtime.clock import WALL_CLOCK, Clock
from pabal.transport.base import Transport
from pabal.transport.collective import Collective

# Gymnasium namespaces whose environments register when this module is imported.
ENV_MODULES = {"pabal": "pabal.env"}


def make_env(cfg: EnvConfig, for_eval: bool = False) -> gym.Env:
    """A gymnasium env by id and kwargs, with Box spaces and the configured time limit."""
    namespace = cfg.id.split("/")[0] if "/" in cfg.id else None
    if namespace in ENV_MODULES:
        importlib.import_module(ENV_MODULES[namespace])
    try:
        kwargs = {**cfg.kwargs, **cfg.eval_kwargs} if for_eval else cfg.kwargs
        env = gym.make(cfg.id, max_episode_steps=cfg.max_episode_steps, **kwargs)
    except gym.error.Error as exc:
        raise ConfigError(f"env.id: cannot make {cfg.id!r}: {exc}") from None
    except (TypeError, ValueError) as exc:  # an unknown keyword, or a value out of range
        raise ConfigError(f"env.kwargs: {cfg.id} rejects them: {exc}") from None
    for name, space in (("observation", env.observation_space), ("action", env.action_space)):
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            env.close()
            raise ConfigError(f"env.id: {cfg.id} needs a flat Box {name} space, has {space}")
    return env


def resolve_device(name: str) -> torch.device:
    """`auto` picks CUDA where it exists; actors always stay on the CPU."""
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("run.device: cuda requested but torch sees no CUDA device")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def space_dims(env: gym.Env) -> tuple[int, np.ndarray, np.ndarray]:
    # A run's envs observe and act in boxes: vectors in, bounded vectors out.
    space = cast(gym.spaces.Box, env.action_space)
    return (
        cast(gym.spaces.Box, env.observation_space).shape[0],
        space.low.astype(np.float32),
        space.high.astype(np.float32),
    )


# torch's probes of the CPU features that compute bf16 natively.
BF16_CPU_CHECKS = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")


def native_bf16(device: torch.device) -> bool:
    """Whether `device` computes bf16 in hardware (AVX512-BF16 or AMX on a CPU); elsewhere
    torch emulates it, far slower than fp32. True when torch cannot tell."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    checks = [getattr(torch.cpu, name, None) for name in BF16_CPU_CHECKS]
    known = [check for check in checks if check is not None]
    return not known or any(check() for check in known)


def build_model(cfg: TrainConfig, env: gym.Env, device: torch.device) -> DSACModel:
    if cfg.algo.precision == "bf16" and not native_bf16(device):
        warnings.warn(
            f"algo.precision: bf16 on a {device.type} without native bf16 (AVX512-BF16 or AMX "
            "on a CPU) is emulated and runs far slower than fp32 (an order of magnitude in "
            "bench/bench_learner.py); use fp32 here",
            RuntimeWarning,
            stacklevel=2,
        )
    torch.manual_seed(cfg.run.seed)
    obs_dim, low, high = space_dims(env)
    model = DSACModel(obs_dim, torch.from_numpy(low), torch.from_numpy(high), cfg.algo)
    return model.to(device) if device.type != "cpu" else model


def scope(cfg: TrainConfig) -> Scope:
    """What the run's processes can send, with the env's and the model's sizes."""
    return Scope.of(cfg, model_shapes(cfg))


def model_shapes(cfg: TrainConfig) -> Shapes:
    """The env's dimensions and the model's weight groups, from a model built for the count
    alone (with torch's random state left as it was)."""
    env = make_env(cfg.env)
    obs_dim, low, high = space_dims(env)
    env.close()
    with torch.random.fork_rng(devices=[]):
        model = DSACModel(obs_dim, torch.from_numpy(low), torch.from_numpy(high), cfg.algo)
    return Shapes(obs_dim, low.size, {g: model.flat[g].numel() for g in DSACModel.GROUPS})


def build_policy(cfg: TrainConfig, env: gym.Env) -> TanhGaussianPolicy:
    """A CPU policy copy for an actor or the evaluator (weights arrive from the owner)."""
    obs_dim, low, high = space_dims(env)
    a = cfg.algo
    return TanhGaussianPolicy(
        obs_dim,
        torch.from_numpy(low),
        torch.from_numpy(high),
        layers=a.hidden_layers,
        units=a.hidden_units,
        activation=a.activation,
    )


def build_actor(
    cfg: TrainConfig, index: int, env: gym.Env, transport: Transport, num_buffers: int
) -> ActorRole:
    num_actors = cfg.topology.actors if cfg.mode != "single" else 1  # single: one of each
    return ActorRole(
        index,
        env,
        build_policy(cfg, env),
        transport,
        num_buffers=num_buffers,
        chunk_size=cfg.actor.chunk_size,
        warmup_steps=cfg.buffer.warmup_steps // num_actors,
        seed=cfg.run.seed + 1000 * (index + 1),
        uniform_warmup=cfg.buffer.warmup_actions == "uniform",
        make_env=lambda: make_env(cfg.env),
        demonstrator=build_demonstrator(cfg.buffer.demonstrator),
        n_step=cfg.algo.n_step,
        gamma=cfg.algo.gamma,
    )


def build_demonstrator(entry_point: str | None) -> Demonstrator | None:
    """The warm-up demonstrator named "module:callable" (buffer.demonstrator), or None."""
    if entry_point is None:
        return None
    module, _, name = entry_point.partition(":")
    try:
        factory = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"buffer.demonstrator: cannot load {entry_point!r} ({exc})") from None
    demonstrator = factory() if callable(factory) else None
    if not (
        callable(getattr(demonstrator, "act", None))
        and callable(getattr(demonstrator, "reset", None))
    ):
        raise ConfigError(
            f"buffer.demonstrator: {entry_point!r} does not make an object with reset() and act()"
        )
    return demonstrator


def build_buffer(
    cfg: TrainConfig,
    index: int,
    env: gym.Env,
    transport: Transport,
    num_buffers: int,
    num_actors: int = 1,
) -> BufferRole:
    obs_dim, low, _ = space_dims(env)
    b = cfg.buffer
    replay = ReplayBuffer(max(b.capacity // num_buffers, 1), obs_dim, low.size)
    limiter = SampleToInsertRatio(
        b.samples_per_insert, buffer_min_fill(cfg), shard_tolerance(cfg, num_buffers, num_actors)
    )
    return BufferRole(index, replay, limiter, transport, seed=cfg.run.seed + 2000 * (index + 1))


def shard_tolerance(cfg: TrainConfig, num_buffers: int, num_actors: int) -> float:
    """A shard's share of `buffer.ratio_tolerance`, raised to room for two chunks in flight per
    actor: the insert credit actors share (`FlowMessage`) then never leaves them idle."""
    b, share = cfg.buffer, cfg.buffer.ratio_tolerance / num_buffers
    if b.samples_per_insert is None:
        return share
    in_flight = 2 * num_actors * cfg.actor.chunk_size / num_buffers
    return max(share, b.samples_per_insert * in_flight)


def build_learner(
    cfg: TrainConfig,
    index: int,
    model: DSACModel,
    transport: Transport,
    num_buffers: int,
    num_learners: int,
    shares_model: bool = False,
    clock: Clock = WALL_CLOCK,
) -> LearnerRole:
    plan = round_plan(cfg, num_learners)
    batch_size = cfg.algo.batch_size
    group = None if plan is None else plan.group_of(index)
    if plan is not None and group is not None:  # this learner's share of its rounds' batches
        members = plan.members(group)
        batch_size = batch_shares(batch_size, len(members))[members.index(index)]
    return LearnerRole(
        index,
        model,
        transport,
        num_buffers=num_buffers,
        batch_size=batch_size,
        gradients_per_version=cfg.learner.gradients_per_version,
        plan=plan,
        seed=cfg.run.seed + 3000 * (index + 1),
        shares_model=shares_model,
        clock=clock,
    )


def build_reducing_learner(
    cfg: TrainConfig,
    index: int,
    model: DSACModel,
    optimizer: DSACOptimizer,
    transport: Transport,
    collective: Collective,
    coordinator: GroupCoordinator | None = None,
    clock: Clock = WALL_CLOCK,
) -> ReducingLearnerRole:
    """A member of the learners' group under owner.combine allreduce; learner 0 (beside the
    owner, on its model and optimizer) with the `coordinator` that forms the groups."""
    batches = BatchSource(
        transport,
        first_buffer=index,
        num_buffers=cfg.topology.buffers,
        batch_size=cfg.algo.batch_size,
    )
    return ReducingLearnerRole(
        index,
        model,
        optimizer,
        transport,
        collective,
        batches,
        batch_size=cfg.algo.batch_size,
        budget=cfg.budget.updates,
        seed=cfg.run.seed + 3000 * (index + 1),
        coordinator=coordinator,
        clock=clock,
    )


def build_owner(
    cfg: TrainConfig,
    model: DSACModel,
    transport: Transport,
    num_learners: int,
    clock: Clock = WALL_CLOCK,
) -> ParameterOwnerRole:
    optimizer = DSACOptimizer(model, total_updates=cfg.budget.updates)
    return ParameterOwnerRole(
        model,
        optimizer,
        transport,
        combine=cfg.owner.combine,
        learners=num_learners,
        plan=round_plan(cfg, num_learners),
        max_staleness=cfg.owner.max_staleness or 0,
        publish_interval=cfg.owner.publish_interval,
        clock=clock,
    )


def build_evaluator(cfg: TrainConfig, env: gym.Env, transport: Transport) -> EvaluatorRole:
    return EvaluatorRole(
        env,
        build_policy(cfg, env),
        transport,
        episodes=cfg.eval.episodes,
        best_of=cfg.eval.best_of,
        seed=cfg.eval.first_seed,
        best_dir=Path(cfg.run.dir) / cfg.run.name / "checkpoints",
    )
