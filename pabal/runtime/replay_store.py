"""Each buffer's transitions on disk, so that neither a restarted buffer process nor a resumed
run starts over from an empty replay (which costs a refill and, measured over an hour of
faults, much of what the run had learned).

A buffer writes `replay/buffer-<i>.pt` in its node's run directory every
`buffer.save_interval_s` and whenever it stops, atomically and with its digest as checkpoints
are (`pabal.checkpoint.save_verified`). A buffer process reads it back when it starts in a run
directory that holds one: after a crash or a hang (the supervisor's restart) or a `--resume`.
A fresh run removes the directory (`RunDir`). A file of another env config, of other sizes or
one that does not verify is set aside with one line, and the buffer starts empty.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from pabal.checkpoint import CheckpointError, load_verified, save_verified
from pabal.config import TrainConfig
from pabal.roles.buffer import BufferRole
from pabal.rundir import REPLAY_DIR

ARRAYS = ("obs", "next_obs", "action", "reward", "terminated", "truncated")


def replay_path(cfg: TrainConfig, index: int) -> Path:
    return Path(cfg.run.dir) / cfg.run.name / REPLAY_DIR / f"buffer-{index}.pt"


def env_key(cfg: TrainConfig) -> str:
    """What the stored transitions depend on: the env and its arguments."""
    return json.dumps(cfg.env.model_dump(mode="json"), sort_keys=True)


def save_replay(path: Path, role: BufferRole, key: str) -> None:
    """The filled part of the replay, the ratio's counts and `key`; raises CheckpointError."""
    state = role.replay.state()
    save_verified(
        path,
        {
            "env": key,
            "arrays": {name: torch.from_numpy(state[name]) for name in ARRAYS},
            "cursor": int(state["cursor"]),
            "inserted": int(state["inserted"]),
            "sampled": role.sampled,
        },
    )


def restore_replay(path: Path, role: BufferRole, key: str) -> str | None:
    """Fill the replay from `path`; a line saying what was restored or why not (None: there
    is no file)."""
    if not path.exists():
        return None
    try:
        state = load_verified(path)
        if state.get("env") != key:
            raise CheckpointError(f"{path}: transitions of another env config")
        arrays = {name: state["arrays"][name].numpy() for name in ARRAYS}
        _check_shapes(path, role, arrays)
        sampled = int(state["sampled"])
        role.replay.restore({**arrays, "cursor": state["cursor"], "inserted": state["inserted"]})
        role.sampled = sampled
    except (CheckpointError, KeyError, TypeError, ValueError, AttributeError) as exc:
        role.replay.size = role.replay.cursor = role.replay.inserted = 0  # nothing half-read
        aside = path.with_name(path.name + ".unused")
        try:
            path.replace(aside)
        except OSError as moved:
            return f"{exc}; cannot set it aside ({moved.strerror}), starting empty"
        return f"{exc}; set aside as {aside.name}, starting empty"
    return f"restored {len(role.replay):,} transitions from {path}"


def _check_shapes(path: Path, role: BufferRole, arrays: dict) -> None:
    replay = role.replay
    want = {"obs": replay.obs.shape[1:], "next_obs": replay.obs.shape[1:]}
    want["action"] = replay.action.shape[1:]
    for name, shape in want.items():
        if arrays[name].shape[1:] != shape:
            raise CheckpointError(f"{path}: {name} of shape {arrays[name].shape[1:]}, not {shape}")
    if len(arrays["reward"]) > replay.capacity:
        raise CheckpointError(f"{path}: more transitions than this buffer's capacity")
