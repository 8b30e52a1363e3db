"""Single-process mode: the cluster's drivers, all in one process, stepped in a fixed order over
the in-process transport.

`host` builds them exactly as it builds a cluster process's (`pabal.runtime.drivers`), and the
cluster's `Recorder` writes the run's metrics, so the two modes differ only in the transport and
the clock: a `StepClock` times the drivers' rules by passes of the loop, so that with one torch
thread a seed gives the same run every time. This one process hosts every role, so the parameter
owner's checkpoints carry every role's state (RNG states, counters) and a resumed run continues
where it stopped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pabal.config import TopologyConfig, TrainConfig
from pabal.messages import EvalMessage
from pabal.progress import TrainingProgress
from pabal.rundir import RunDir
from pabal.runtime.clock import StepClock
from pabal.runtime.drivers import (
    ActorDriver,
    Driver,
    EvaluatorDriver,
    OwnerDriver,
    host,
)
from pabal.runtime.recorder import Recorder
from pabal.runtime.signals import StopRequest
from pabal.transport.inproc import InProcTransport

# The one process's roles, in the order they step: the owner applies what learner 0 computed in
# the pass before, the learner computes on the weights just updated, then come the buffer, the
# actor and the evaluator (which scores an evaluation point's policy in the pass it is reached).
PROCESS = (("owner", 0), ("learner", 0), ("buffer", 0), ("actor", 0), ("evaluator", 0))
ONE_OF_EACH = TopologyConfig(actors=1, buffers=1, learners=1)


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
    """Builds every role's driver from the config and steps them, one pass at a time."""

    def __init__(self, cfg: TrainConfig, run_dir: RunDir) -> None:
        """Resumes from the run directory's newest checkpoint when it has one (`--resume`)."""
        self.cfg = cfg.model_copy(update={"topology": ONE_OF_EACH})
        self.run_dir = run_dir
        self.transport = InProcTransport()
        self.clock = StepClock()
        self.drivers: list[Driver] = host(self.cfg, list(PROCESS), self.transport, 0, self.clock)
        by_role = dict(zip((role for role, _ in PROCESS), self.drivers, strict=True))
        self._owner: OwnerDriver = by_role["owner"]  # type: ignore[assignment]
        self._actor: ActorDriver = by_role["actor"]  # type: ignore[assignment]
        self._evaluator: EvaluatorDriver = by_role["evaluator"]  # type: ignore[assignment]
        self.model, self.owner, self.actor = self._owner.model, self._owner.role, self._actor.role
        self.recorder = Recorder(self.cfg, run_dir, self.transport)
        self._observe()

    def run(self) -> Summary:
        """Train to the budget; SIGINT or SIGTERM (Ctrl-C, `kill`, a scheduler's preemption)
        stops at the end of the current pass with a final checkpoint."""
        r = self.recorder
        progress = TrainingProgress(self.cfg, enabled=self.cfg.run.progress)
        stop = StopRequest()
        interrupted = False
        self.run_dir.event("start", updates=r.updates, env_steps=r.env_steps)
        with progress:
            try:
                while not r.budget_reached():
                    if stop:
                        raise KeyboardInterrupt
                    self.step()
                    progress.update(r.env_steps, r.updates, r.recent_returns, r.last_eval)
            except KeyboardInterrupt:
                interrupted = True
                self.run_dir.event("interrupted")
            finally:
                stop.restore()
            error = self._finish(final=not interrupted)
            progress.finish(r.env_steps, r.updates, r.recent_returns, r.last_eval)
        self.run_dir.event("stop", updates=r.updates, env_steps=r.env_steps)
        return Summary(
            env_steps=r.env_steps,
            updates=r.updates,
            episodes=self.actor.episodes,
            interrupted=interrupted,
            evaluations=list(self._evaluator.results),
            run_dir=self.run_dir.root,
            checkpoint_error=error,
        )

    def step(self) -> None:
        """One pass: every driver steps once, then the clock moves and the record is kept."""
        for driver in self.drivers:
            driver.step()
        self.clock.advance()
        self._observe()

    def _observe(self) -> None:
        for (role, index), driver in zip(PROCESS, self.drivers, strict=True):
            self.recorder.observe(role, index, driver.counters())
        self.recorder.poll()

    def _finish(self, final: bool) -> str | None:
        """Every driver leaves as a cluster process's would, the owner last (its final
        checkpoint then holds the others' final state); returns a final checkpoint's error."""
        self.owner.publish_policy()  # the newest version, for the evaluator's final score
        for driver in (d for d in self.drivers if d is not self._owner):
            driver.finish(final)
        self._owner.finish(final)
        self._observe()
        error = self._owner.last_checkpoint_error
        if error is not None:
            self.run_dir.event("error", message=error)
        return error

    def close(self) -> None:
        self.actor.env.close()
        self._evaluator.env.close()
        self.run_dir.close()
