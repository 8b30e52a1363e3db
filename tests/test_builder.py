"""What the builder says about the machine it builds on."""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
import torch

from pabal import builder
from pabal.config import load_config


@pytest.mark.parametrize(
    "precision, native, warns",
    [("bf16", False, True), ("bf16", True, False), ("fp32", False, False)],
)
def test_bf16_on_a_cpu_that_only_emulates_it_warns(monkeypatch, precision, native, warns):
    for name in builder.BF16_CPU_CHECKS:
        monkeypatch.setattr(torch.cpu, name, lambda: native, raising=False)
    sets = [f"algo.precision={precision}", "algo.hidden_layers=1", "algo.hidden_units=8"]
    cfg = load_config(None, sets)
    env = gym.make("Pendulum-v1")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        builder.build_model(cfg, env, torch.device("cpu"))
    env.close()
    assert any("algo.precision: bf16" in str(w.message) for w in caught) == warns
