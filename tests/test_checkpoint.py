"""Checkpoints: atomic, verified, and the last complete one always loads."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pabal.checkpoint import (
    CheckpointError,
    NoCheckpoint,
    load_best,
    load_latest,
    read_index,
    recover,
    save_best,
    save_checkpoint,
)
from pabal.config import ConfigError
from pabal.rundir import RunDir
from pabal.testing.damage import DAMAGE, NONE, checkpoints, flip_byte

REPO = Path(__file__).resolve().parents[1]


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
    with pytest.raises(NoCheckpoint, match="no checkpoint yet"):
        load_latest(tmp_path)
    with pytest.raises(NoCheckpoint):
        recover(tmp_path)


def test_a_damaged_best_policy_is_refused(tmp_path):
    save_best(tmp_path, state(7))
    assert load_best(tmp_path)["version"] == 7
    flip_byte(tmp_path / "best.pt")
    with pytest.raises(CheckpointError, match=r"best\.pt: checksum mismatch"):
        load_best(tmp_path)


def test_each_checkpoint_carries_its_digest(tmp_path):
    path = save_checkpoint(tmp_path, 7, state(7), keep=3)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert (tmp_path / f"{path.name}.sha256").read_text().strip() == digest
    assert read_index(tmp_path) == ([recover(tmp_path).entry], None)


def three_checkpoints(directory: Path) -> list[bytes]:
    for v in (100, 200, 300):
        save_checkpoint(directory, v, state(v), keep=3)
    return [p.read_bytes() for p in checkpoints(directory)]


@pytest.mark.parametrize(("damage", "resumes_from"), DAMAGE.values(), ids=DAMAGE.keys())
def test_a_damaged_directory_recovers_the_newest_valid_checkpoint_or_refuses(
    tmp_path, damage, resumes_from
):
    """The index is not the only truth: the checkpoint files are verified themselves."""
    three_checkpoints(tmp_path)
    damage(tmp_path)
    left = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    if resumes_from is NONE:
        with pytest.raises(CheckpointError, match="no checkpoint verifies") as exc:
            recover(tmp_path)
        assert "\n" not in str(exc.value) and "ckpt-0000000100.pt" in str(exc.value)
        assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == left  # nothing touched
        with pytest.raises(CheckpointError):
            load_latest(tmp_path)
        return
    expected = (300, 200)[resumes_from]
    assert load_latest(tmp_path)["version"] == expected
    found = recover(tmp_path)
    assert found.entry.updates == expected and found.rebuilt and found.problems
    assert [e.updates for e in read_index(tmp_path)[0]] == [
        v for v in (300, 200, 100) if v <= expected
    ]
    again = recover(tmp_path)  # the index now lists what verifies; a bad file is still told
    assert not again.rebuilt and set(again.problems) <= set(found.problems)


def test_a_save_after_a_damaged_index_deletes_no_valid_checkpoint(tmp_path):
    """Retention never deletes a checkpoint of a lineage whose index it could not read."""
    before = three_checkpoints(tmp_path)
    (tmp_path / "latest.json").write_text('{"file": "x"')
    save_checkpoint(tmp_path, 400, state(400), keep=3)
    assert [p.read_bytes() for p in checkpoints(tmp_path)][1:] == before
    assert [e.updates for e in read_index(tmp_path)[0]] == [400, 300, 200, 100]
    save_checkpoint(tmp_path, 500, state(500), keep=3)  # from a whole index: retention again
    assert [e.updates for e in read_index(tmp_path)[0]] == [500, 400, 300]
    assert len(checkpoints(tmp_path)) == 3


def test_a_corrupt_unlisted_file_is_never_taken_nor_deleted(tmp_path):
    three_checkpoints(tmp_path)
    (tmp_path / "latest.json").unlink()
    flip_byte(checkpoints(tmp_path)[0])
    corrupt = checkpoints(tmp_path)[0].read_bytes()
    assert torch.load(checkpoints(tmp_path)[0], weights_only=True)["version"] == 300  # loads!
    assert load_latest(tmp_path)["version"] == 200  # but its digest file tells
    for v in (400, 500, 600, 700):
        save_checkpoint(tmp_path, v, state(v), keep=2)
    assert (tmp_path / "ckpt-0000000300.pt").read_bytes() == corrupt
    assert load_latest(tmp_path)["version"] == 700


def test_a_checkpoint_the_index_missed_is_taken_and_kept_in_retention(tmp_path):
    """A crash between a checkpoint's rename and the index's write leaves it unlisted."""
    three_checkpoints(tmp_path)
    index = (tmp_path / "latest.json").read_bytes()
    save_checkpoint(tmp_path, 400, state(400), keep=3)
    (tmp_path / "latest.json").write_bytes(index)
    assert load_latest(tmp_path)["version"] == 400
    for v in (500, 600, 700):
        save_checkpoint(tmp_path, v, state(v), keep=3)
    assert [p.name for p in checkpoints(tmp_path)] == [
        "ckpt-0000000700.pt", "ckpt-0000000600.pt", "ckpt-0000000500.pt"
    ]  # fmt: skip


def test_a_committed_run_without_digest_files_verifies_by_its_index(tmp_path):
    directory = tmp_path / "checkpoints"
    shutil.copytree(REPO / "training" / "merge-2core-safe" / "checkpoints", directory)
    assert not list(directory.glob("*.sha256"))
    assert recover(directory).describe() == "resuming from ckpt-0000121269.pt (updates 121,269)"
    flip_byte(checkpoints(directory)[0])
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        recover(directory)


def test_keeps_only_the_newest(tmp_path):
    for v in range(5):
        save_checkpoint(tmp_path, v, state(v), keep=2)
    assert sorted(p.name for p in tmp_path.glob("ckpt-*")) == [
        "ckpt-0000000003.pt",
        "ckpt-0000000003.pt.sha256",
        "ckpt-0000000004.pt",
        "ckpt-0000000004.pt.sha256",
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
    assert not (tmp_path / "ckpt-0000000002.pt.sha256").exists()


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
