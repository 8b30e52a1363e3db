"""What each role's process does around its role object: start-up, counters, shutdown.

The role classes are the ones single-process mode runs; a driver only adds what a process on
its own needs (its own env or model, checkpoints, throttling, counters for its heartbeat).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Protocol, cast

import torch

from pabal import builder, metrics
from pabal.algo.dsac import DSACModel, DSACOptimizer
from pabal.checkpoint import CheckpointError, NoCheckpoint, load_latest, save_checkpoint
from pabal.config import ConfigError, TrainConfig, group_size
from pabal.messages import EvalMessage, FlowMessage
from pabal.roles.evaluator import Evaluation
from pabal.roles.reducing import GroupCoordinator, reduced_numel
from pabal.runtime.clock import WALL_CLOCK, Clock
from pabal.runtime.replay_store import env_key, replay_path, restore_replay, save_replay
from pabal.transport.base import Channel, Subscription, Transport
from pabal.transport.collective import Collective, GlooCollective, SoloCollective, StoreHost

# Weights are broadcast again after this long without an update.
REPUBLISH_S = 0.5
# Actors and the evaluator get the policy at most this often: each copy costs every one of them
# a decode, and a few updates' lag changes nothing an actor does (single mode: every 5 passes).
POLICY_INTERVAL_S = 0.05
# A buffer repeats its flow state this often (actors that start late or missed one hear it).
FLOW_INTERVAL_S = 0.5


class Driver(Protocol):
    """One role in its process: stepped by the process's loop, reporting counters for its
    heartbeat, its state kept in the parameter owner's checkpoint when the owner's process
    hosts it (all of them in single mode)."""

    def step(self) -> bool:
        """Do one unit of work; False when there was none (the loop may then sleep)."""

    def counters(self) -> dict[str, float]: ...

    def save(self) -> dict[str, Any]:
        """What a resumed run needs beyond the owner's state (RNG states, counters)."""

    def restore(self, state: dict[str, Any]) -> None: ...

    def finish(self, final: bool) -> None:
        """Leave cleanly; `final`: the run reached its budget (as opposed to being stopped)."""


class ActorDriver:
    """An env and a policy copy, sending each buffer at most its share of that buffer's insert
    credit (`FlowMessage`) until the buffer speaks again."""

    def __init__(
        self,
        cfg: TrainConfig,
        index: int,
        transport: Transport,
        restarted: bool = False,
    ):
        env = builder.make_env(cfg.env)
        self.role = builder.build_actor(cfg, index, env, transport, cfg.topology.buffers)
        if restarted:  # a restarted actor acts on the policy at once
            self.role.warmup_steps = 0
        self._flow: Subscription[FlowMessage] = transport.subscribe(Channel.FLOW)
        self._share = 1.0 / cfg.topology.actors
        # Per buffer: this actor's share of its last credit, and what had been sent it then.
        self._granted: dict[int, tuple[float, int]] = {}
        self.paused = 0

    def step(self) -> bool:
        for flow in self._flow.drain():
            self._granted[flow.buffer] = (flow.credit * self._share, self.role.sent_to[flow.buffer])
        # Act only once a buffer is known to listen (Zenoh drops what nobody subscribes to),
        # and only while some buffer has credit left for this actor.
        target = self._buffer_with_credit(self.role.pending)
        if target is None:
            self._send_partial_chunk()
            self.paused += 1
            self.role.update()
            return False
        self.role.next_buffer = target
        return self.role.step()

    def _send_partial_chunk(self) -> None:
        """A paused actor sends what waits for its next chunk, as far as credit is left: a share
        can be smaller than a chunk, and actors that each kept one would wait for buffers that
        wait for them."""
        target = self._buffer_with_credit(0) if self.role.pending else None
        if target is not None:
            self.role.next_buffer = target
            self.role.flush(int(self._credit_left(0)[target]))

    def _credit_left(self, pending: int) -> dict[int, float]:
        """Per buffer, this actor's share of its credit left after `pending` more transitions."""
        return {
            b: share - (self.role.sent_to[b] - sent) - pending
            for b, (share, sent) in self._granted.items()
        }

    def _buffer_with_credit(self, pending: int) -> int | None:
        """The buffer with the most of this actor's credit left after `pending` more
        transitions, if one more fits in it."""
        left = self._credit_left(pending)
        best = max(left, key=left.__getitem__, default=None)
        return best if best is not None and left[best] >= 1 else None

    def counters(self) -> dict[str, float]:
        r = self.role
        last = {} if r.last_return is None else {"last_return": r.last_return}
        return {
            **last,
            "env_steps": r.env_steps,
            "episodes": r.episodes,
            "weight_version": r.version,
            "paused": self.paused,
            "env_failures": r.env_failures,
        }

    def save(self) -> dict[str, Any]:
        r = self.role
        return {
            "env_steps": r.env_steps,
            "episodes": r.episodes,
            "rng": r.rng.bit_generator.state,
            "generator": r.generator.get_state(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        r = self.role
        r.env_steps, r.episodes = int(state["env_steps"]), int(state["episodes"])
        r.rng.bit_generator.state = state["rng"]
        r.generator.set_state(state["generator"])

    def finish(self, final: bool) -> None:
        self.role.flush()
        self.role.env.close()


class BufferDriver:
    """A replay shard; the worker loop's `pump` answers the learners' batch requests."""

    def __init__(
        self, cfg: TrainConfig, index: int, transport: Transport, clock: Clock = WALL_CLOCK
    ):
        env = builder.make_env(cfg.env)
        t = cfg.topology
        self.role = builder.build_buffer(cfg, index, env, transport, t.buffers, t.actors)
        env.close()
        self.index = index
        self.transport = transport
        self.clock = clock
        self._said: tuple[int, float] | None = None  # (credit, when) last published
        # A new message is worth sending once every actor could send another chunk.
        self._regrant = cfg.topology.actors * cfg.actor.chunk_size
        self._store = replay_path(cfg, index)
        self._store_key = env_key(cfg)
        self._save_every = cfg.buffer.save_interval_s
        self._saved_at = clock()
        self.save_errors = 0
        if self._save_every is not None:
            said = restore_replay(self._store, self.role, self._store_key)
            if said is not None:
                print(f"buffer {index}: {said}", flush=True)

    def step(self) -> bool:
        did = self.role.step()
        self._publish_flow()
        if self._save_every is not None and self.clock() - self._saved_at >= self._save_every:
            self.save_replay()
        return did

    def save_replay(self) -> None:
        """Write the transitions; a failure (full disk) is counted and said, and the buffer
        goes on serving."""
        self._saved_at = self.clock()
        try:
            save_replay(self._store, self.role, self._store_key)
        except CheckpointError as exc:
            self.save_errors += 1
            print(f"buffer {self.index}: error: {exc}", flush=True)

    def _publish_flow(self) -> None:
        """Tell actors how much to send: at once when the credit runs out or has grown by a
        chunk per actor since the last message, and every FLOW_INTERVAL_S in any case."""
        credit, now = self.role.insert_credit(), self.clock()
        said = self._said
        if (
            said is None
            or (credit == 0) != (said[0] == 0)
            or credit - said[0] >= self._regrant
            or now - said[1] > FLOW_INTERVAL_S
        ):
            self.transport.publish(Channel.FLOW, FlowMessage(self.index, credit))
            self._said = (credit, now)

    def counters(self) -> dict[str, float]:
        r = self.role
        return {
            "buffer_fill": len(r.replay),
            "buffer_capacity": r.replay.capacity,
            "inserted": r.replay.inserted,
            "sampled": r.sampled,
            "refused": r.refused,
            "accepting": float(r.insert_credit() > 0),
            "replay_save_errors": self.save_errors,
        }

    def save(self) -> dict[str, Any]:
        """The sampling RNG (the transitions have a file of their own: `replay_store`)."""
        return {"rng": self.role.rng.bit_generator.state}

    def restore(self, state: dict[str, Any]) -> None:
        self.role.rng.bit_generator.state = state["rng"]

    def finish(self, final: bool) -> None:
        if self._save_every is not None:
            self.save_replay()


class LearnerState:
    """What a learner of either exchange keeps in the owner's checkpoint: its sampling RNG and
    its count of gradients."""

    role: Any

    def save(self) -> dict[str, Any]:
        return {"generator": self.role.generator.get_state(), "steps": self.role.steps}

    def restore(self, state: dict[str, Any]) -> None:
        self.role.generator.set_state(state["generator"])
        self.role.steps = int(state["steps"])


class LearnerDriver(LearnerState):
    """Its own copy of the model, loaded from the owner's broadcasts, or in the owner's process
    the owner's model itself."""

    def __init__(
        self,
        cfg: TrainConfig,
        index: int,
        transport: Transport,
        owner_model: DSACModel | None = None,
        clock: Clock = WALL_CLOCK,
    ):
        if owner_model is None:
            env = builder.make_env(cfg.env)
            model = builder.build_model(cfg, env, builder.resolve_device(cfg.run.device))
            env.close()
            model.version = -1  # unknown until the owner's weights arrive
        t = cfg.topology
        self.role = builder.build_learner(
            cfg,
            index,
            owner_model or model,
            transport,
            t.buffers,
            t.learners,
            shares_model=owner_model is not None,
            clock=clock,
        )

    def step(self) -> bool:
        return self.role.step()

    def counters(self) -> dict[str, float]:
        r = self.role
        return {
            "updates": r.steps,
            "weight_version": r.model.version,
            "spare": float(r.spare),
            "waiting": r.waiting,
            "starved": r.starved,
            "rejected": r.rejected,
        }

    def finish(self, final: bool) -> None:
        return None


class OwnerDriver:
    """Applies gradients, broadcasts weights, and checkpoints (resuming from the last one),
    with the state of every role its process hosts (`adopt`)."""

    def __init__(
        self, cfg: TrainConfig, index: int, transport: Transport, clock: Clock = WALL_CLOCK
    ):
        self.cfg = cfg
        self.clock = clock
        env = builder.make_env(cfg.env)
        device = builder.resolve_device(cfg.run.device)
        self.model = builder.build_model(cfg, env, device)
        env.close()
        self.role = builder.build_owner(cfg, self.model, transport, cfg.topology.learners, clock)
        self.role.policy_interval_s = POLICY_INTERVAL_S
        # Each life of the owner gets a larger incarnation than the last (see WeightsMessage).
        self.model.incarnation = time.time_ns() // 1000
        self.directory = Path(cfg.run.dir) / cfg.run.name / "checkpoints"
        self.checkpoint_errors = 0
        self.last_checkpoint_error: str | None = None
        self.peers: dict[str, Driver] = {}  # the other roles of this process, by role name
        self._loaded = self._restore()
        self.resumed_from = self.role.version
        self._last_checkpoint = self.role.version
        self._published_version = self.role.version
        self._published_at = clock()
        self._last_point = self.role.version // cfg.eval.interval_updates
        self._final_sent = False
        self.role.publish()

    def _restore(self) -> dict[str, Any]:
        """The newest checkpoint that verifies; none only when none was written. When some were
        and none verifies, starting over would train a second run into the first's directory:
        refused (a restart cannot mend it)."""
        try:
            state = load_latest(self.directory)
        except NoCheckpoint:
            return {}
        except CheckpointError as exc:
            raise ConfigError(f"cannot resume: {exc}") from None
        self.role.restore(state["owner"])
        print(f"owner: resumed from checkpoint at version {self.role.version}", flush=True)
        return state

    def adopt(self, peers: dict[str, Driver]) -> None:
        """Keep `peers`' state in every checkpoint; a resumed run restores theirs too."""
        self.peers = peers
        for name, driver in peers.items():
            if name in self._loaded:
                driver.restore(self._loaded[name])
        self._loaded = {}

    def step(self) -> bool:
        did = self.role.step()
        self._policy_for_evaluation()
        interval = self.cfg.run.checkpoint_interval_updates
        if self.role.version - self._last_checkpoint >= interval:
            self.checkpoint()
        self._republish_when_quiet()
        return did

    def _policy_for_evaluation(self) -> None:
        """The policy of each evaluation point and of the budget goes out at once: the
        evaluator then scores that version, and the last one before the run stops."""
        version = self.role.version
        point = version // self.cfg.eval.interval_updates
        final = version >= self.cfg.budget.updates
        if point != self._last_point or (final and not self._final_sent):
            self.role.publish_policy()
            self._last_point, self._final_sent = point, final

    def _republish_when_quiet(self) -> None:
        """With no updates for a while (no learner yet, or all restarting), repeat the weights
        so that a newly started learner or actor is not left waiting for the next update."""
        now = self.clock()
        if self.role.version != self._published_version:
            self._published_version, self._published_at = self.role.version, now
        elif now - self._published_at > REPUBLISH_S:
            self.role.publish()
            self._published_at = now

    def checkpoint(self) -> None:
        """Write a checkpoint; a failure (full disk) is reported and training goes on."""
        state = {"owner": self.role.save(), **{n: d.save() for n, d in self.peers.items()}}
        self._last_checkpoint = self.role.version
        try:
            save_checkpoint(self.directory, self.role.version, state, self.cfg.run.keep_checkpoints)
        except CheckpointError as exc:
            self.checkpoint_errors += 1
            self.last_checkpoint_error = str(exc)
            print(f"owner: error: {exc}", flush=True)
            return
        self.last_checkpoint_error = None

    def counters(self) -> dict[str, float]:
        r = self.role
        values: dict[str, float] = {
            "updates": r.version,
            "weight_version": r.version,
            "stale_dropped": r.stale_dropped,
            "partial_rounds": r.partial_rounds,
            "rejected": r.rejected,
            "resumed_from": self.resumed_from,
            "checkpoint_errors": self.checkpoint_errors,
        }
        values.update(r.last_stats)
        for g, opt in r.optimizer.optimizers.items():
            values[metrics.learning_rate(g)] = opt.param_groups[0]["lr"]
        return values

    def save(self) -> dict[str, Any]:
        return self.role.save()

    def restore(self, state: dict[str, Any]) -> None:
        self.role.restore(state)

    def finish(self, final: bool) -> None:
        self.checkpoint()


class EvaluatorDriver:
    """Evaluates the newest policy each time the owner's version crosses the interval, one
    episode per step (so that the process keeps heartbeating through a long evaluation)."""

    def __init__(self, cfg: TrainConfig, index: int, transport: Transport):
        self.cfg = cfg
        self.env = builder.make_env(cfg.env, for_eval=True)
        self.role = builder.build_evaluator(cfg, self.env, transport)
        self._done: int | None = None  # the last interval evaluated (or current at start)
        self._running: Evaluation | None = None
        self.results: list[EvalMessage] = []  # every evaluation's (a resumed run's: scores)

    def step(self) -> bool:
        if self._running is None:
            self.role.update()  # the policy stays fixed while an evaluation is under way
            if not self._point_crossed():
                return False
            self._running = Evaluation(self.role.version)
        self._play()
        return True

    def _play(self) -> None:
        assert self._running is not None
        result = self.role.play(self._running)
        if result is not None:
            self.results.append(result)
            self._running = None

    def _point_crossed(self) -> bool:
        if self.role.version < 0:
            return False
        interval = self.role.version // self.cfg.eval.interval_updates
        if self._done is None:
            self._done = interval
        if interval <= self._done:
            return False
        self._done = interval
        return True

    def counters(self) -> dict[str, float]:
        r = self.role
        return {"weight_version": r.version, "evaluations": r.evaluations}

    def save(self) -> dict[str, Any]:
        scored = [(e.version, e.score) for e in self.results]
        return {"evaluations": self.role.evaluations, "scored": scored}

    def restore(self, state: dict[str, Any]) -> None:
        self.role.evaluations = int(state["evaluations"])
        scored = state.get("scored", ())
        self.results = [EvalMessage(int(v), (), float(s)) for v, s in scored]

    def finish(self, final: bool) -> None:
        """Complete the evaluation under way, then score a policy that crossed an evaluation
        point before the stop came: the last one is not lost. At the budget (`final`), score
        the newest policy if no evaluation has."""
        while self._running is not None:
            self._play()
        while self.step() and self._running is not None:
            pass
        self.role.update()
        if final and self._newest_unscored():
            self._running = Evaluation(self.role.version)
            while self._running is not None:
                self._play()
        self.env.close()

    def _newest_unscored(self) -> bool:
        """Whether the newest policy is one no evaluation has scored, nor one at or past the
        budget (a cluster's owner runs on a little past it until it is stopped)."""
        held = self.role.version
        last = self.results[-1].version if self.results else -1
        return held >= 0 and last < min(held, self.cfg.budget.updates)


# The drivers whose rules are timed, and so read the process's clock.
class ReducingLearnerDriver(LearnerState):
    """A member of the learners' group (owner.combine allreduce): its own replica and optimizer,
    or beside the parameter owner the owner's, with the rendezvous store and the coordinator
    that forms the groups."""

    def __init__(
        self,
        cfg: TrainConfig,
        index: int,
        transport: Transport,
        owner: OwnerDriver | None = None,
        clock: Clock = WALL_CLOCK,
    ):
        # Below the heartbeat timeout: a member waiting on a stopped peer gives up in time
        # to heartbeat, and is never itself taken for hung.
        timeout_s = cfg.cluster.heartbeat_timeout_s / 2
        self.owner = owner
        coordinator, store = None, None
        if owner is not None:
            model, optimizer = owner.model, owner.role.optimizer
            port = 0
            if cfg.topology.learners > 1:
                host_ = StoreHost(timeout_s)
                port, store = host_.port, host_.store
                self._store_host = host_  # the store lives as long as this process
            coordinator = GroupCoordinator(
                transport, cfg.topology.learners, port, clock, max_members=group_size(cfg)
            )
        else:
            env = builder.make_env(cfg.env)
            model = builder.build_model(cfg, env, builder.resolve_device(cfg.run.device))
            env.close()
            optimizer = DSACOptimizer(model, total_updates=cfg.budget.updates)
        collective: Collective = (
            GlooCollective(timeout_s, store, shared_numel=reduced_numel(model))
            if cfg.topology.learners > 1
            else SoloCollective()
        )
        self.role = builder.build_reducing_learner(
            cfg, index, model, optimizer, transport, collective, coordinator, clock
        )

    def step(self) -> bool:
        did = self.role.step()
        if self.owner is not None:
            self.owner.role.last_stats = self.role.last_stats
        return did

    def counters(self) -> dict[str, float]:
        r = self.role
        return {
            "updates": r.steps,
            "weight_version": r.model.version,
            "spare": float(not r.in_group),  # standing by, or between groups
            "waiting": r.waiting,
            "starved": r.starved,
            "rejected": r.batches.rejected,
            "group_size": len(r.members),
            "groups_formed": r.groups_formed,
            "failed_rounds": r.failed_rounds,
            "collective_bytes": r.collective_bytes,
            **{f"{part}_s": seconds for part, seconds in r.seconds.items()},
        }

    def finish(self, final: bool) -> None:
        self.role.collective.leave()


TIMED = ("buffer", "learner", "owner")
DRIVERS: dict[str, type] = {
    "actor": ActorDriver,
    "buffer": BufferDriver,
    "learner": LearnerDriver,
    "owner": OwnerDriver,
    "evaluator": EvaluatorDriver,
}


def make_driver(
    cfg: TrainConfig,
    role: str,
    index: int,
    transport: Transport,
    restarts: int,
    clock: Clock = WALL_CLOCK,
) -> Driver:
    torch.set_num_threads(cfg.run.threads)
    if role == "learner" and cfg.owner.combine == "allreduce":
        return ReducingLearnerDriver(cfg, index, transport, clock=clock)
    if role == "actor":  # the one role whose start depends on its past lives
        return ActorDriver(cfg, index, transport, restarted=restarts > 0)
    if role in TIMED:
        return DRIVERS[role](cfg, index, transport, clock=clock)
    return DRIVERS[role](cfg, index, transport)


def host(
    cfg: TrainConfig,
    procs: list[tuple[str, int]],
    transport: Transport,
    restarts: int,
    clock: Clock = WALL_CLOCK,
) -> list[Driver]:
    """The drivers of one process (`pabal.config.processes`), in the order they step: a learner
    beside the parameter owner computes on the owner's model, and the owner's checkpoints keep
    the state of every role beside it. The transport refuses what the run cannot send."""
    transport.scope = builder.scope(cfg)
    drivers: list[Driver] = []
    owner: OwnerDriver | None = None
    for role, index in procs:
        if role == "learner" and owner is not None:
            if cfg.owner.combine == "allreduce":
                drivers.append(ReducingLearnerDriver(cfg, index, transport, owner, clock))
            else:
                drivers.append(
                    LearnerDriver(cfg, index, transport, owner_model=owner.model, clock=clock)
                )
            continue
        driver = make_driver(cfg, role, index, transport, restarts, clock)
        drivers.append(driver)
        if role == "owner":
            owner = cast(OwnerDriver, driver)  # make_driver's driver for "owner"
    if owner is not None:
        owner.adopt({r: d for (r, _), d in zip(procs, drivers, strict=True) if d is not owner})
    return drivers
