"""The training progress display: a rich bar on a terminal, plain periodic lines otherwise."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from pabal.config import TrainConfig

PLAIN_INTERVAL_S = 30.0


class TrainingProgress:
    """Shows env steps, updates, recent episode return and the latest evaluation score."""

    def __init__(self, cfg: TrainConfig, enabled: bool = True) -> None:
        self.budget = cfg.budget
        self.console = Console(stderr=True)
        self.live = enabled and self.console.is_terminal
        self.plain = enabled and not self.live
        self._last_plain = 0.0
        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TextColumn("{task.fields[status]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=self.console,
            disable=not self.live,
        )
        self._task = self._progress.add_task("training", total=1.0, status="")

    def __enter__(self) -> TrainingProgress:
        self._progress.__enter__()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._progress.__exit__(exc_type, exc, tb)

    def fraction(self, env_steps: int, updates: int) -> float:
        done = updates / self.budget.updates
        if self.budget.env_steps is not None:
            done = max(done, env_steps / self.budget.env_steps)
        return min(done, 1.0)

    def update(
        self, env_steps: int, updates: int, returns: Iterable[float], eval_score: float | None
    ) -> None:
        """Shows the latest figures: at once on a terminal, every PLAIN_INTERVAL_S otherwise."""
        self._show(env_steps, updates, returns, eval_score, final=False)

    def finish(
        self, env_steps: int, updates: int, returns: Iterable[float], eval_score: float | None
    ) -> None:
        """The last word, once the final evaluation is in: shown whatever the interval, so a
        run's last line is its end (100% when it reached its budget) and its final score."""
        self._show(env_steps, updates, returns, eval_score, final=True)

    def _show(
        self,
        env_steps: int,
        updates: int,
        returns: Iterable[float],
        eval_score: float | None,
        final: bool,
    ) -> None:
        if not (self.live or self.plain):
            return
        recent = list(returns)
        ret = f"{sum(recent) / len(recent):.1f}" if recent else "-"
        score = f"{eval_score:.1f}" if eval_score is not None else "-"
        status = f"steps {env_steps:,}  updates {updates:,}  return {ret}  eval {score}"
        if self.live:
            self._progress.update(
                self._task, completed=self.fraction(env_steps, updates), status=status
            )
            if final:
                self._progress.refresh()
            return
        now = time.monotonic()
        if final or now - self._last_plain >= PLAIN_INTERVAL_S:
            self._last_plain = now
            pct = 100 * self.fraction(env_steps, updates)
            print(f"[{pct:5.1f}%] {status}", file=sys.stderr, flush=True)
