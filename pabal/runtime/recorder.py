"""The run's record: metrics.csv rows, progress figures and the budget, from what roles report.

Both modes feed one `Recorder`: the cluster's leader with every process's heartbeats, single
mode with its drivers' counters after each pass; episodes and evaluations arrive on their
channels either way. So a config writes the same metric names in both modes.
"""

from __future__ import annotations

from collections.abc import Mapping

from pabal import metrics
from pabal.config import TrainConfig
from pabal.messages import EpisodeMessage, EvalMessage
from pabal.roles.evaluator import record_evaluation
from pabal.rundir import RunDir
from pabal.transport.base import Channel, Subscription, Transport

RECENT_RETURNS = 20  # episodes in the progress line's mean return
# The owner's counters that go to metrics.csv: the learner's statistics and the owner's rates
# (a heartbeat's transport counters stay in the heartbeat, for pabal-monitor).
OWNER_ROWS = ("learner", "owner")


class Recorder:
    """Turns the run's telemetry into metrics.csv rows and budget decisions."""

    def __init__(self, cfg: TrainConfig, run_dir: RunDir, transport: Transport) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.episodes: Subscription[EpisodeMessage] = transport.subscribe(Channel.EPISODES)
        self.evals: Subscription[EvalMessage] = transport.subscribe(Channel.EVAL)
        self._actor_base: dict[int, float] = {}
        self._actor_last: dict[int, float] = {}
        self._buffer_fill: dict[int, float] = {}
        self.updates = 0
        self.recent_returns: list[float] = []
        self.last_eval: float | None = None
        self._last_logged: int | None = None

    @property
    def env_steps(self) -> int:
        return int(sum(self._actor_base.get(i, 0) + v for i, v in self._actor_last.items()))

    def observe(self, role: str, index: int, counters: Mapping[str, float]) -> None:
        """One role's counters (a heartbeat's, or a driver's in single mode)."""
        if role == "actor":
            self._count_actor(index, counters.get("env_steps", 0.0))
        elif role == "buffer":
            self._buffer_fill[index] = counters.get("buffer_fill", 0.0)
        elif role == "owner":
            self.updates = int(counters.get("updates", self.updates))
            self._log_owner(counters)

    def poll(self) -> None:
        """Record the episodes and evaluations that have arrived."""
        for ep in self.episodes.drain():
            if ep.exploring_start:
                values = {metrics.EXPLORING_RETURN: ep.episode_return}
            else:
                self.recent_returns = [*self.recent_returns, ep.episode_return][-RECENT_RETURNS:]
                values = {
                    metrics.EPISODE_RETURN: ep.episode_return,
                    metrics.EPISODE_LENGTH: ep.length,
                }
            self.run_dir.write_metrics(self.env_steps, self.updates, values)
        for ev in self.evals.drain():
            self.last_eval = ev.score
            record_evaluation(self.run_dir, self.env_steps, ev, self.cfg.eval.best_of)

    def _count_actor(self, index: int, steps: float) -> None:
        """Sum env steps across actor restarts (a restarted actor counts from zero again)."""
        last = self._actor_last.get(index, 0.0)
        if steps < last:
            self._actor_base[index] = self._actor_base.get(index, 0.0) + last
        self._actor_last[index] = steps

    def _log_owner(self, counters: Mapping[str, float]) -> None:
        """The learner's statistics and the owner's rates, once per log interval."""
        interval = self.cfg.run.log_interval_updates
        if self._last_logged is None:  # where the run starts (or resumes)
            self._last_logged = self.updates
        if self.updates // interval <= self._last_logged // interval:
            return
        self._last_logged = self.updates
        values = {k: v for k, v in counters.items() if k.partition("/")[0] in OWNER_ROWS}
        values[metrics.STALE_DROPPED] = counters.get("stale_dropped", 0.0)
        values[metrics.BUFFER_SIZE] = sum(self._buffer_fill.values())
        self.run_dir.write_metrics(self.env_steps, self.updates, values)

    def budget_reached(self) -> bool:
        b = self.cfg.budget
        return self.updates >= b.updates or (
            b.env_steps is not None and self.env_steps >= b.env_steps
        )
