"""A preallocated numpy ring buffer of transitions with uniform sampling.

Storage is the raw float32 transition (obs, action, reward, next obs) plus one byte each for
termination and truncation; nothing is allocated after construction.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from pabal.messages import Batch, TransitionChunk


class ReplayBuffer:
    """Fixed-capacity FIFO of transitions; the oldest are overwritten once full."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.uint8)
        self.truncated = np.zeros(capacity, np.uint8)
        self.cursor = 0  # next slot to write
        self.size = 0
        self.inserted = 0  # total ever inserted

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        arrays = (
            self.obs,
            self.next_obs,
            self.action,
            self.reward,
            self.terminated,
            self.truncated,
        )
        return sum(a.nbytes for a in arrays)

    def add(self, chunk: TransitionChunk) -> None:
        """Insert a chunk, wrapping around the end of the ring."""
        n = len(chunk)
        if n > self.capacity:  # only the newest `capacity` transitions can survive
            chunk = _tail(chunk, self.capacity)
            self.inserted += n - self.capacity
            n = self.capacity
        idx = (self.cursor + np.arange(n)) % self.capacity
        self.obs[idx] = chunk.obs
        self.next_obs[idx] = chunk.next_obs
        self.action[idx] = chunk.action
        self.reward[idx] = chunk.reward
        self.terminated[idx] = chunk.terminated
        self.truncated[idx] = chunk.truncated
        self.cursor = (self.cursor + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        self.inserted += n

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch[np.ndarray]:
        """Uniform sample with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(
            obs=self.obs[idx],
            action=self.action[idx],
            reward=self.reward[idx],
            next_obs=self.next_obs[idx],
            terminated=self.terminated[idx].astype(np.float32),
        )

    def state(self) -> dict[str, np.ndarray | int]:
        """Contents for a checkpoint (only the filled part)."""
        n = self.size
        return {
            "obs": self.obs[:n],
            "next_obs": self.next_obs[:n],
            "action": self.action[:n],
            "reward": self.reward[:n],
            "terminated": self.terminated[:n],
            "truncated": self.truncated[:n],
            "cursor": self.cursor,
            "inserted": self.inserted,
        }

    def restore(self, state: Mapping[str, Any]) -> None:
        n = len(state["reward"])
        if n > self.capacity:
            raise ValueError(f"checkpoint holds {n} transitions, capacity is {self.capacity}")
        for name in ("obs", "next_obs", "action", "reward", "terminated", "truncated"):
            getattr(self, name)[:n] = state[name]
        self.size = n
        self.cursor = int(state["cursor"]) % self.capacity
        self.inserted = int(state["inserted"])


def _tail(chunk: TransitionChunk, n: int) -> TransitionChunk:
    return TransitionChunk(
        actor=chunk.actor,
        obs=chunk.obs[-n:],
        action=chunk.action[-n:],
        reward=chunk.reward[-n:],
        next_obs=chunk.next_obs[-n:],
        terminated=chunk.terminated[-n:],
        truncated=chunk.truncated[-n:],
    )
