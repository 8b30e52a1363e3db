"""Where the runtime reads the time: the wall clock in a cluster, a loop count in single mode.

Every timed rule of the drivers and roles (flow re-grants, the policy interval, republishing
when quiet, a learner's pacing, a sync round's timeout) reads a `Clock`. Single-process mode
steps every driver in one loop and advances a `StepClock` once per pass, so those rules fire
at the same pass in every run of a seed, and the run stays deterministic.
"""

from __future__ import annotations

import time
from collections.abc import Callable

Clock = Callable[[], float]  # seconds, monotonic
WALL_CLOCK: Clock = time.monotonic
# Single mode's nominal time per pass: 100 passes per second, about what one pass (an env step
# and an update) takes on a CPU core, so a rule timed for the cluster means about as many
# updates here.
PASS_S = 0.01


class StepClock:
    """A clock that moves only when `advance` is called: `PASS_S` per pass of the loop."""

    def __init__(self, pass_s: float = PASS_S) -> None:
        self.pass_s = pass_s
        self.passes = 0

    def __call__(self) -> float:
        return self.passes * self.pass_s

    def advance(self) -> None:
        self.passes += 1
