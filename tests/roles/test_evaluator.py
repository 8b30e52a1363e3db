"""The evaluator keeps the policy that did best on the validation scenes, across resumes."""

from __future__ import annotations

import torch

from pabal.algo.networks import TanhGaussianPolicy
from pabal.messages import EvalMessage
from pabal.roles.evaluator import EvaluatorRole, validation_key
from pabal.transport.inproc import InProcTransport


def evaluator(tmp_path, seed=0) -> EvaluatorRole:
    torch.manual_seed(seed)
    policy = TanhGaussianPolicy(3, torch.tensor([-1.0]), torch.tensor([1.0]), 1, 8, "relu")
    return EvaluatorRole(
        None, policy, InProcTransport(), episodes=4, best_of=1, seed=0, best_dir=tmp_path
    )


def result(version, outcomes, score=0.0) -> EvalMessage:
    return EvalMessage(version, (score,) * len(outcomes), score, tuple(outcomes))


def test_success_rate_first_then_score():
    assert validation_key(result(1, ["success", "collision"], -5.0)) == (0.5, -5.0)
    assert validation_key(result(1, ["success"] * 2, -9.0)) > validation_key(
        result(2, ["success", "timeout"], 100.0)
    )
    assert validation_key(result(1, ["", ""], 3.0)) == (0.0, 3.0)  # no outcomes: the score


def test_only_a_better_result_replaces_the_best(tmp_path):
    role = evaluator(tmp_path)
    role._keep_if_best(result(10, ["success", "timeout"]))
    first = torch.load(tmp_path / "best.pt", weights_only=True)
    assert first["version"] == 10 and first["success_rate"] == 0.5
    role._keep_if_best(result(20, ["timeout", "timeout"], 50.0))  # worse success, better score
    assert torch.load(tmp_path / "best.pt", weights_only=True)["version"] == 10
    role._keep_if_best(result(30, ["success", "success"]))
    assert torch.load(tmp_path / "best.pt", weights_only=True)["version"] == 30


def test_a_resumed_evaluator_knows_the_best_so_far(tmp_path):
    evaluator(tmp_path)._keep_if_best(result(10, ["success", "success"]))
    resumed = evaluator(tmp_path, seed=1)
    assert resumed.best_key == (1.0, 0.0)
    resumed._keep_if_best(result(20, ["success", "timeout"]))
    assert torch.load(tmp_path / "best.pt", weights_only=True)["version"] == 10
