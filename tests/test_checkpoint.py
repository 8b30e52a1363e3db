"""Checkpoints: atomic, verified, and the last complete one always loads."""

from __future__ import annotations

import errno
import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest
import torch

from pabal.checkpoint import CheckpointError, load_latest, save_checkpoint
from pabal.config import ConfigError
from pabal.rundir import RunDir


def state(v: int) -> dict:
    return {"version": v, "w": torch.full((1000,), float(v))}


def test_newest_corrupt_falls_back_to_previous(tmp_path):
    save_checkpoint(tmp_path, 1, state(1), keep=3)
    newest = save_checkpoint(tmp_path, 2, state(2), keep=3)
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    assert load_latest(tmp_path)["version"] == 1


def test_all_corrupt_is_a_clear_error(tmp_path):
    path = save_checkpoint(tmp_path, 1, state(1), keep=3)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_latest(tmp_path)


def test_nothing_written_yet(tmp_path):
    with pytest.raises(CheckpointError, match="none written yet"):
        load_latest(tmp_path)


def test_keeps_only_the_newest(tmp_path):
    for v in range(5):
        save_checkpoint(tmp_path, v, state(v), keep=2)
    assert sorted(p.name for p in tmp_path.glob("ckpt-*")) == [
        "ckpt-0000000003.pt",
        "ckpt-0000000004.pt",
    ]
    assert [e["updates"] for e in json.loads((tmp_path / "latest.json").read_text())] == [4, 3]


def test_disk_full_keeps_last_good(tmp_path, monkeypatch):
    save_checkpoint(tmp_path, 1, state(1), keep=3)

    def full(*_args, **_kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(CheckpointError, match=r"No space left on device.*ckpt-0000000001\.pt"):
        save_checkpoint(tmp_path, 2, state(2), keep=3)
    monkeypatch.undo()
    assert load_latest(tmp_path)["version"] == 1
    assert not list(tmp_path.glob("*.tmp"))


def test_unpickling_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    path = tmp_path / "ckpt-0000000009.pt"
    torch.save({"x": Evil()}, path)
    import hashlib

    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    (tmp_path / "latest.json").write_text(
        json.dumps([{"file": path.name, "updates": 9, "sha256": digest}])
    )
    with pytest.raises(CheckpointError, match="UnpicklingError"):
        load_latest(tmp_path)


def test_unwritable_run_dir_is_a_config_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(ConfigError, match=r"run\.dir: cannot write"):
        RunDir(blocker / "run", resume=False)


WRITER = """
import sys, torch
from pathlib import Path
from pabal.checkpoint import save_checkpoint
d = Path(sys.argv[1])
v = int(sys.argv[2])
while True:
    v += 1
    save_checkpoint(d, v, {"version": v, "w": torch.full((2_000_000,), float(v))}, keep=2)
    print(v, flush=True)
"""


def test_kill_9_during_writes_never_leaves_a_bad_latest(tmp_path):
    """Kill a process that writes checkpoints back to back, 8 times at random moments."""
    rng = random.Random(0)
    version = 0
    for _ in range(8):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path), str(version)],
            stdout=subprocess.PIPE,
            text=True,
        )
        proc.stdout.readline()  # one write done; the next is under way
        time.sleep(rng.random() * 0.3)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        loaded = load_latest(tmp_path)
        assert loaded["version"] > version  # progress survives, nothing half-written loads
        assert torch.equal(loaded["w"], torch.full((2_000_000,), float(loaded["version"])))
        version = loaded["version"]
