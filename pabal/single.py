"""Single-process mode: one actor, buffer, learner, parameter owner and evaluator in one loop.

The roles are the same classes the distributed runtime runs as processes; they talk through an
`InProcTransport`. With one torch thread the run is deterministic for a given seed.
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from pabal import builder, metrics
from pabal.checkpoint import CheckpointError, load_latest, save_checkpoint
from pabal.config import TrainConfig
from pabal.messages import EpisodeMessage, EvalMessage
from pabal.progress import TrainingProgress
from pabal.roles.evaluator import record_evaluation
from pabal.rundir import RunDir
from pabal.runtime.signals import StopRequest
from pabal.transport.base import Channel, Subscription
from pabal.transport.inproc import InProcTransport

# At most this many updates per env step, so the learner can catch up after a refusal.
MAX_UPDATES_PER_STEP = 4


@dataclass
class Summary:
    """What a finished (or interrupted) run reports."""

    env_steps: int
    updates: int
    episodes: int
    interrupted: bool
    evaluations: list[EvalMessage] = field(default_factory=list)
    run_dir: Path | None = None
    checkpoint_error: str | None = None


class SingleProcessTrainer:
    """Builds every role from the config and steps them in a fixed order."""

    def __init__(self, cfg: TrainConfig, run_dir: RunDir, resume: bool = False) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        torch.set_num_threads(cfg.run.threads)
        device = builder.resolve_device(cfg.run.device)
        self.transport = InProcTransport()
        env = builder.make_env(cfg.env)  # the actor's; it rebuilds it after a failure
        self.eval_env = builder.make_env(cfg.env, for_eval=True)
        self.model = builder.build_model(cfg, env, device)
        self.owner = builder.build_owner(cfg, self.model, self.transport, num_learners=1)
        self.learner = builder.build_learner(
            cfg, 0, self.model, self.transport, num_buffers=1, num_learners=1, shares_model=True
        )
        self.buffer = builder.build_buffer(cfg, 0, env, self.transport, num_buffers=1)
        self.actor = builder.build_actor(cfg, 0, env, self.transport, num_buffers=1)
        self.evaluator = builder.build_evaluator(cfg, self.eval_env, self.transport)
        self._episodes: Subscription[EpisodeMessage] = self.transport.subscribe(Channel.EPISODES)
        self.recent_returns: deque[float] = deque(maxlen=20)
        self.evaluations: list[EvalMessage] = []
        if resume:
            self._restore(load_latest(run_dir.checkpoints))
        self.owner.publish()

    # ----------------------------------------------------------------- loop
    def run(self) -> Summary:
        """Train to the budget; SIGINT or SIGTERM (Ctrl-C, `kill`, a scheduler's preemption)
        stops at the end of the current iteration with a final checkpoint."""
        cfg = self.cfg
        progress = TrainingProgress(cfg, enabled=cfg.run.progress)
        stop = StopRequest()
        interrupted = False
        self.run_dir.event("start", updates=self.owner.version, env_steps=self.actor.env_steps)
        try:
            with progress:
                while not self._budget_reached():
                    if stop:
                        raise KeyboardInterrupt
                    self._iteration()
                    progress.update(
                        self.actor.env_steps,
                        self.owner.version,
                        self.recent_returns,
                        self.evaluations[-1].score if self.evaluations else None,
                    )
        except KeyboardInterrupt:
            interrupted = True
            self.run_dir.event("interrupted")
        finally:
            stop.restore()
        if not interrupted and (
            not self.evaluations or self.evaluations[-1].version != self.owner.version
        ):
            self._evaluate()
        final_error = self._checkpoint()
        self.run_dir.event("stop", updates=self.owner.version, env_steps=self.actor.env_steps)
        return Summary(
            env_steps=self.actor.env_steps,
            updates=self.owner.version,
            episodes=self.actor.episodes,
            interrupted=interrupted,
            evaluations=self.evaluations,
            run_dir=self.run_dir.root,
            checkpoint_error=final_error,
        )

    def _iteration(self) -> None:
        cfg = self.cfg
        self.actor.step()
        self.buffer.step()
        before = self.owner.version
        for _ in range(MAX_UPDATES_PER_STEP):
            if self._budget_reached() or not self.learner.step():
                break
            self.owner.step()
        self._collect_episodes()
        after = self.owner.version
        if _crossed(before, after, cfg.run.log_interval_updates):
            self._log_learner()
        if _crossed(before, after, cfg.eval.interval_updates):
            self._evaluate()
        if _crossed(before, after, cfg.run.checkpoint_interval_updates):
            self._checkpoint()

    def _budget_reached(self) -> bool:
        budget = self.cfg.budget
        if self.owner.version >= budget.updates:
            return True
        return budget.env_steps is not None and self.actor.env_steps >= budget.env_steps

    # ------------------------------------------------------------- metrics
    def _collect_episodes(self) -> None:
        for ep in self._episodes.drain():
            self.recent_returns.append(ep.episode_return)
            self.run_dir.write_metrics(
                ep.env_steps,
                self.owner.version,
                {metrics.EPISODE_RETURN: ep.episode_return, metrics.EPISODE_LENGTH: ep.length},
            )

    def _log_learner(self) -> None:
        values = dict(self.owner.last_stats)
        values[metrics.BUFFER_SIZE] = float(len(self.buffer.replay))
        values[metrics.STALE_DROPPED] = float(self.owner.stale_dropped)
        for g, opt in self.owner.optimizer.optimizers.items():
            values[metrics.learning_rate(g)] = opt.param_groups[0]["lr"]
        self.run_dir.write_metrics(self.actor.env_steps, self.owner.version, values)

    def _evaluate(self) -> None:
        result = self.evaluator.evaluate()
        self.evaluations.append(result)
        record_evaluation(self.run_dir, self.actor.env_steps, result, self.cfg.eval.best_of)

    # --------------------------------------------------------- checkpoints
    def _checkpoint(self) -> str | None:
        """Write a checkpoint; on failure log it, keep training, and return the error."""
        try:
            save_checkpoint(
                self.run_dir.checkpoints,
                self.owner.version,
                self._state(),
                self.cfg.run.keep_checkpoints,
            )
        except CheckpointError as exc:
            self.run_dir.event("error", message=str(exc))
            print(f"pabal: error: {exc}", file=sys.stderr)
            return str(exc)
        return None

    def _state(self) -> dict[str, Any]:
        return {
            "owner": self.owner.save(),
            "actor": {
                "env_steps": self.actor.env_steps,
                "episodes": self.actor.episodes,
                "rng": self.actor.rng.bit_generator.state,
                "generator": self.actor.generator.get_state(),
            },
            "learner": {
                "generator": self.learner.generator.get_state(),
                "steps": self.learner.steps,
            },
            "buffer": {"rng": self.buffer.rng.bit_generator.state},
            "evaluator": {"evaluations": self.evaluator.evaluations},
            "evaluations": [{"version": e.version, "score": e.score} for e in self.evaluations],
        }

    def _restore(self, state: dict[str, Any]) -> None:
        """Continue with the same weights, optimizer states, alpha, schedule position and counters.

        The replay buffer is not checkpointed: it refills to `buffer.min_fill` from the restored
        policy before learning resumes.
        """
        self.owner.restore(state["owner"])
        actor = state["actor"]
        self.actor.env_steps = int(actor["env_steps"])
        self.actor.episodes = int(actor["episodes"])
        self.actor.rng.bit_generator.state = actor["rng"]
        self.actor.generator.set_state(actor["generator"])
        self.learner.generator.set_state(state["learner"]["generator"])
        self.learner.steps = int(state["learner"]["steps"])
        self.buffer.rng.bit_generator.state = state["buffer"]["rng"]
        self.evaluator.evaluations = int(state["evaluator"]["evaluations"])
        self.evaluations = [
            EvalMessage(version=e["version"], returns=(), score=e["score"])
            for e in state["evaluations"]
        ]

    def close(self) -> None:
        self.actor.env.close()
        self.eval_env.close()
        self.run_dir.close()


def _crossed(before: int, after: int, interval: int) -> bool:
    """Whether a multiple of `interval` lies in (before, after]."""
    return after // interval > before // interval
