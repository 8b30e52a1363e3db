"""Shared test helpers: tiny configs that train in seconds."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from pabal.config import TrainConfig, validate_config

# Property tests: derandomized in CI (the same examples on every run, so a new counterexample
# cannot turn up on the day a change must land); random locally, with the example database, so
# that new ones do turn up while someone is there to look.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


def tiny_config(run_dir: Path, **sections) -> TrainConfig:
    """Pendulum with small networks and budgets; sections override whole config sections."""
    data = {
        "run": {
            "name": "tiny",
            "dir": str(run_dir),
            "seed": 0,
            "checkpoint_interval_updates": 100,
            "log_interval_updates": 50,
            "progress": False,
        },
        "env": {"id": "Pendulum-v1", "max_episode_steps": 50},
        "algo": {"hidden_layers": 1, "hidden_units": 16, "batch_size": 16},
        "buffer": {"capacity": 1000, "min_fill": 64, "warmup_steps": 64, "samples_per_insert": 16},
        "eval": {"interval_updates": 100, "episodes": 2, "best_of": 1},
        "budget": {"updates": 100000, "env_steps": 300},
    }
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value}
    return validate_config(data)


@pytest.fixture
def tiny(tmp_path: Path):
    return lambda **sections: tiny_config(tmp_path / "runs", **sections)
