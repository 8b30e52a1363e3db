"""The tiny cluster config that tests and harnesses start from: Pendulum, a 1×32 network and
buffers of a few thousand transitions, so a cluster trains in seconds."""

from __future__ import annotations

from typing import Any


def tiny_cluster(name: str, endpoint: str, updates: int, **sections: dict[str, Any]) -> dict:
    """A 1/1/1 cluster listening on `endpoint`; each keyword updates that section's keys."""
    config: dict[str, dict[str, Any]] = {
        "run": {
            "name": name,
            "progress": False,
            "checkpoint_interval_updates": 100,
            "log_interval_updates": 50,
        },
        "env": {"id": "Pendulum-v1", "max_episode_steps": 50},
        "algo": {"hidden_layers": 1, "hidden_units": 32, "batch_size": 32},
        "buffer": {"capacity": 5000, "min_fill": 100, "warmup_steps": 100},
        "topology": {"actors": 1, "buffers": 1, "learners": 1},
        "eval": {"interval_updates": 100, "episodes": 1, "best_of": 1},
        "budget": {"updates": updates},
        "cluster": {"listen": [endpoint]},
    }
    for section, values in sections.items():
        config[section] = {**config.get(section, {}), **values}
    return {"mode": "cluster", **config}
