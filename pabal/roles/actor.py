"""Actor: runs one environment with a copy of the policy and ships transitions to buffers."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any, Protocol, cast

import gymnasium as gym
import numpy as np
import torch

from pabal.algo.networks import TanhGaussianPolicy
from pabal.messages import EpisodeMessage, TransitionChunk
from pabal.roles.nstep import NStepAccumulator, Transition
from pabal.roles.policy_copy import PolicyCopy
from pabal.transport.base import Channel, Transport


class Demonstrator(Protocol):
    """A scripted driver whose actions fill the warm-up (buffer.warmup_actions: demonstrator)."""

    def reset(self) -> None: ...

    def act(self, env: gym.Env, obs: np.ndarray) -> np.ndarray: ...


class ActorRole:
    """select_action / observe / update, plus `step` = one env step (Acme's Actor, with a loop)."""

    def __init__(
        self,
        index: int,
        env: gym.Env,
        policy: TanhGaussianPolicy,
        transport: Transport,
        *,
        num_buffers: int,
        chunk_size: int,
        warmup_steps: int,
        seed: int,
        uniform_warmup: bool = True,
        make_env: Callable[[], gym.Env] | None = None,
        demonstrator: Demonstrator | None = None,
        n_step: int = 1,
        gamma: float = 0.99,
    ) -> None:
        self.index = index
        self.env = env
        self.make_env = make_env  # to rebuild the env after a simulator failure
        self.env_failures = 0
        self.policy = policy
        self.transport = transport
        self.num_buffers = num_buffers
        self.chunk_size = chunk_size
        self.warmup_steps = warmup_steps
        self.uniform_warmup = uniform_warmup
        self.demonstrator = demonstrator
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.env_steps = 0
        self.episodes = 0
        # Where the next chunk goes: round-robin, unless a driver steers it (flow credit).
        self.next_buffer = index % num_buffers
        self.sent_to = [0] * num_buffers  # transitions sent to each buffer
        self._chunk: list[Transition] = []
        self._n_step = NStepAccumulator(n_step, gamma)
        self._episode_return = 0.0
        self._episode_length = 0
        self.last_return: float | None = None
        self.copy = PolicyCopy(policy, transport)
        self._obs: np.ndarray  # the current observation, from _start_episode on
        self._start_episode(seed)

    def select_action(self, obs: np.ndarray) -> np.ndarray:
        """During the warm-up: uniform random, or the demonstrator's; otherwise (and during a
        "policy" warm-up) a sample of pi(.|s)."""
        space = cast(gym.spaces.Box, self.env.action_space)  # as the policy's (builder.space_dims)
        warming_up = self.env_steps < self.warmup_steps or self.version < 0
        if warming_up and self.demonstrator is not None:
            return np.asarray(self.demonstrator.act(self.env, obs), np.float32)
        if warming_up and self.uniform_warmup:
            return self.rng.uniform(space.low, space.high).astype(np.float32)
        with torch.no_grad():
            action, _ = self.policy.sample(torch.as_tensor(obs)[None], self.generator)
        return action[0].numpy()

    def observe(
        self,
        action: np.ndarray,
        next_obs: np.ndarray,
        reward: float,
        terminated: bool,
        truncated: bool,
        info: dict[str, Any],
    ) -> None:
        """Record one transition (as the n-step ones it completes); ship a chunk when full or
        when the episode ends."""
        step = Transition(self._obs, action, reward, next_obs, terminated, truncated)
        self._chunk.extend(self._n_step.push(step))
        self.env_steps += 1
        self._episode_return += float(reward)
        self._episode_length += 1
        if len(self._chunk) >= self.chunk_size or terminated or truncated:
            self.flush()
        if terminated or truncated:
            self._end_episode(info)
        else:
            self._obs = next_obs

    def update(self) -> None:
        """Take the newest policy weights, if newer than ours."""
        self.copy.update()

    @property
    def version(self) -> int:
        return self.copy.version

    @property
    def pending(self) -> int:
        """Transitions waiting for the next chunk."""
        return len(self._chunk)

    def step(self) -> bool:
        self.update()
        action = self.select_action(self._obs)
        try:
            next_obs, reward, terminated, truncated, info = self.env.step(action)
        except Exception as exc:  # a simulator failure must not take the actor down
            if self.make_env is None:
                raise
            self._recover(exc)
            return True
        obs = np.asarray(next_obs, np.float32)
        self.observe(action, obs, float(reward), terminated, truncated, info)
        return True

    def _recover(self, exc: Exception) -> None:
        """Rebuild the env after a failure and discard the broken episode's unsent part."""
        self.env_failures += 1
        print(
            f"actor {self.index}: env failed ({type(exc).__name__}: {exc}); rebuilding", flush=True
        )
        self._chunk = []
        self._n_step.clear()
        self._episode_return, self._episode_length = 0.0, 0
        with contextlib.suppress(Exception):  # a broken env may fail to close; it is replaced
            self.env.close()
        self.env = self.make_env()  # type: ignore[misc]
        self._start_episode(int(self.rng.integers(2**31)))

    def flush(self, limit: int | None = None) -> None:
        """Send what is buffered (at most the `limit` oldest) to the next buffer (round-robin)."""
        n = len(self._chunk) if limit is None else min(limit, len(self._chunk))
        sent, self._chunk = self._chunk[:n], self._chunk[n:]
        if not sent:
            return
        obs, action, reward, next_obs, term, trunc = zip(*sent, strict=True)
        chunk = TransitionChunk(
            actor=self.index,
            obs=np.asarray(obs, np.float32),
            action=np.asarray(action, np.float32),
            reward=np.asarray(reward, np.float32),
            next_obs=np.asarray(next_obs, np.float32),
            terminated=np.asarray(term, np.uint8),
            truncated=np.asarray(trunc, np.uint8),
        )
        self.transport.publish(Channel.TRANSITIONS, chunk, index=self.next_buffer)
        self.sent_to[self.next_buffer] += len(chunk.reward)
        self.next_buffer = (self.next_buffer + 1) % self.num_buffers

    def _end_episode(self, info: dict[str, Any]) -> None:
        self.episodes += 1
        message = EpisodeMessage(
            actor=self.index,
            env_steps=self.env_steps,
            episode_return=self._episode_return,
            length=self._episode_length,
            outcome=str(info.get("outcome", "")),
            exploring_start=bool(info.get("exploring_start", False)),
        )
        self.transport.publish(Channel.EPISODES, message)
        self.last_return = self._episode_return
        self._episode_return, self._episode_length = 0.0, 0
        self._start_episode()

    def _start_episode(self, seed: int | None = None) -> None:
        obs, _ = self.env.reset(seed=seed)
        self._obs = np.asarray(obs, np.float32)
        if self.demonstrator is not None:
            self.demonstrator.reset()
