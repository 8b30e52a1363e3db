"""Evaluator: deterministic episodes on the latest policy, scored as the paper does."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from pabal import metrics
from pabal.algo.networks import TanhGaussianPolicy
from pabal.checkpoint import CheckpointError, load_best, save_best
from pabal.messages import EvalMessage
from pabal.roles.policy_copy import PolicyCopy
from pabal.rundir import RunDir
from pabal.transport.base import Channel, Transport


def eval_metrics(result: EvalMessage) -> dict[str, float]:
    """metrics.csv values of one evaluation: score, mean return and `eval/<outcome>_rate`."""
    values = {
        metrics.EVAL_SCORE: result.score,
        metrics.EVAL_RETURN_MEAN: sum(result.returns) / max(len(result.returns), 1),
    }
    values.update(
        {metrics.outcome_rate(o): r for o, r in metrics.outcome_rates(result.outcomes).items()}
    )
    return values


def record_evaluation(run_dir: RunDir, env_steps: int, result: EvalMessage, best_of: int) -> None:
    """An evaluation into the run directory: its metrics.csv rows and its event."""
    run_dir.write_metrics(env_steps, result.version, eval_metrics(result))
    run_dir.event(
        "eval",
        updates=result.version,
        best_of=best_of,
        episodes=len(result.returns),
        score=result.score,
    )


def validation_key(result: EvalMessage) -> tuple[float, float]:
    """What "better" means when a policy is chosen: the success rate on the validation scenes
    (envs without outcomes: 0), then the paper's score."""
    return metrics.outcome_rates(result.outcomes).get("success", 0.0), result.score


def best_k_mean(returns: list[float], k: int) -> float:
    """The paper's statistic: the average return of the best k episodes."""
    return float(np.mean(sorted(returns, reverse=True)[:k]))


@dataclass
class Evaluation:
    """An evaluation under way: the version it scores and its episodes so far."""

    version: int
    returns: list[float] = field(default_factory=list)
    outcomes: list[str] = field(default_factory=list)


class EvaluatorRole:
    """Runs `episodes` mean-action episodes and publishes the best-`best_of` average."""

    def __init__(
        self,
        env: gym.Env,
        policy: TanhGaussianPolicy,
        transport: Transport,
        *,
        episodes: int,
        best_of: int,
        seed: int,
        best_dir: Path | None = None,
    ) -> None:
        self.env = env
        self.policy = policy
        self.transport = transport
        self.episodes = episodes
        self.best_of = best_of
        self.seed = seed
        self.evaluations = 0
        self.copy = PolicyCopy(policy, transport)
        self.best_dir = best_dir
        self.best_key = self._previous_best()

    def _previous_best(self) -> tuple[float, float] | None:
        """The best so far of a resumed run, so a resumed run never replaces it with worse."""
        if self.best_dir is None:
            return None
        try:
            best = load_best(self.best_dir)
        except CheckpointError:
            return None
        return float(best["success_rate"]), float(best["score"])

    def update(self) -> None:
        """Take the newest policy weights, if newer than ours."""
        self.copy.update()

    @property
    def version(self) -> int:
        return self.copy.version

    def play(self, evaluation: Evaluation) -> EvalMessage | None:
        """Play the evaluation's next episode (a process heartbeats between them); after the
        last, publish the result and return it."""
        total, outcome = self._run_episode(self.seed + len(evaluation.returns))
        evaluation.returns.append(total)
        evaluation.outcomes.append(outcome)
        if len(evaluation.returns) < self.episodes:
            return None
        self.evaluations += 1
        message = EvalMessage(
            version=evaluation.version,
            returns=tuple(evaluation.returns),
            score=best_k_mean(evaluation.returns, self.best_of),
            outcomes=tuple(evaluation.outcomes),
        )
        self.transport.publish(Channel.EVAL, message)
        self._keep_if_best(message)
        return message

    def _keep_if_best(self, result: EvalMessage) -> None:
        key = validation_key(result)
        if self.best_dir is None or (self.best_key is not None and key <= self.best_key):
            return
        flat = torch.nn.utils.parameters_to_vector(self.policy.parameters()).detach().clone()
        state = {
            "version": result.version,
            "policy": flat,
            "success_rate": key[0],
            "score": key[1],
            "outcomes": list(result.outcomes),
        }
        try:
            save_best(self.best_dir, state)
        except CheckpointError as exc:
            print(f"evaluator: error: {exc}", flush=True)
            return
        self.best_key = key

    def _run_episode(self, seed: int) -> tuple[float, str]:
        obs, _ = self.env.reset(seed=seed)
        total, done = 0.0, False
        info: dict[str, Any] = {}
        while not done:
            with torch.no_grad():
                obs_t = torch.as_tensor(np.asarray(obs, np.float32))[None]
                action = self.policy.mean_action(obs_t)[0].numpy()
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            done = terminated or truncated
        return total, str(info.get("outcome", ""))
