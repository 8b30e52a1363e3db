"""n-step transitions from an actor's 1-step ones; the target bootstraps with gamma^n."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from pabal.algo.dsac import DSACModel, _target_returns
from pabal.config import AlgoConfig
from pabal.messages import Batch
from pabal.roles.nstep import NStepAccumulator, Transition


def episode(rewards, end):
    """Transitions of one episode whose states are their step numbers; `end` is "terminated",
    "truncated" or "running" (the episode goes on after these steps)."""
    last = len(rewards) - 1
    return [
        Transition(
            np.array([t]), np.array([0.0]), r, np.array([t + 1]),
            end == "terminated" and t == last, end == "truncated" and t == last,
        )
        for t, r in enumerate(rewards)
    ]  # fmt: skip


def run(n, gamma, steps):
    acc = NStepAccumulator(n, gamma)
    return [out for step in steps for out in acc.push(step)]


@given(
    n=st.integers(1, 6),
    rewards=st.lists(st.floats(-10, 10), min_size=1, max_size=20),
    end=st.sampled_from(["terminated", "truncated", "running"]),
)
def test_sums_targets_and_counts(n, rewards, end):
    gamma, length = 0.9, len(rewards)
    out = run(n, gamma, episode(rewards, end))
    kept = length if end == "terminated" else max(length - n + 1, 0)
    assert [int(t.obs[0]) for t in out] == list(range(kept))
    for t in out:
        start = int(t.obs[0])
        stop = min(start + n, length)
        assert t.reward == pytest.approx(
            sum(gamma**k * rewards[start + k] for k in range(stop - start))
        )
        assert int(t.next_obs[0]) == stop
        assert t.terminated == (end == "terminated" and stop == length)


def test_one_step_is_the_identity():
    steps = episode([1.0, 2.0, 3.0], "terminated")
    assert run(1, 0.99, steps) == steps


def test_a_new_episode_starts_clean():
    acc = NStepAccumulator(3, 0.5)
    for step in episode([1.0, 1.0], "truncated"):
        acc.push(step)
    (first,) = [o for s in episode([4.0, 4.0, 4.0], "running") for o in acc.push(s)]
    assert first.reward == pytest.approx(4.0 + 2.0 + 1.0)


def test_the_target_bootstraps_with_gamma_to_the_n():
    values = {}
    for n in (1, 3):
        cfg = AlgoConfig(hidden_layers=1, hidden_units=8, n_step=n, gamma=0.9, reward_scale=1.0)
        torch.manual_seed(0)
        model = DSACModel(2, torch.tensor([-1.0]), torch.tensor([1.0]), cfg)
        batch = Batch(torch.zeros(4, 2), torch.zeros(4, 1), torch.ones(4), torch.ones(4, 2),
                      torch.tensor([0.0, 0.0, 1.0, 1.0]))  # fmt: skip
        y_q, _ = _target_returns(model, batch, torch.Generator().manual_seed(0))
        values[n] = y_q - 1.0  # the bootstrapped part
    assert torch.allclose(values[3][:2], values[1][:2] * 0.9**2)  # gamma^3 / gamma
    assert torch.all(values[3][2:] == 0.0) and torch.all(values[1][2:] == 0.0)
