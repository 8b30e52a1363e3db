"""n-step transitions: (s_t, a_t, r_t + γ r_{t+1} + ... + γ^(n-1) r_{t+n-1}, s_{t+n}, done).

The learner then bootstraps with γ^n (algo.n_step). A terminated episode's last n-1 steps are
kept with their shorter sums, since nothing is bootstrapped past a terminal state; a truncated
episode's are dropped, because their targets would need a shorter discount than γ^n.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np


class Transition(NamedTuple):
    obs: np.ndarray
    action: np.ndarray
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool


class NStepAccumulator:
    """Push 1-step transitions in order, get back the n-step ones they complete."""

    def __init__(self, n: int, gamma: float) -> None:
        self.n = n
        self.gamma = gamma
        self._pending: deque[tuple[np.ndarray, np.ndarray, float]] = deque()

    def push(self, step: Transition) -> list[Transition]:
        self._pending.append((step.obs, step.action, float(step.reward)))
        if step.terminated:
            out = [self._emit(step.next_obs, True, False) for _ in range(len(self._pending))]
            return out
        out = []
        if len(self._pending) == self.n:
            out.append(self._emit(step.next_obs, False, step.truncated))
        if step.truncated:
            self._pending.clear()
        return out

    def clear(self) -> None:
        self._pending.clear()

    def _emit(self, next_obs: np.ndarray, terminated: bool, truncated: bool) -> Transition:
        total, weight = 0.0, 1.0
        for _, _, reward in self._pending:
            total += weight * reward
            weight *= self.gamma
        obs, action, _ = self._pending.popleft()
        return Transition(obs, action, total, next_obs, terminated, truncated)
