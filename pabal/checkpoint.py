"""Atomic, verifiable checkpoints that load without executing pickled code.

A checkpoint is a `torch.save` of tensors and plain containers, written to a temporary file,
fsynced, renamed into place, and listed with its SHA-256 in `checkpoints/latest.json` only
after the rename. Loading uses `weights_only=True` and checks the digest, so a half-written or
tampered file is never taken for the latest.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch

MANIFEST = "latest.json"
BEST = "best.pt"  # the policy that did best on the validation scenes (written by the evaluator)


class CheckpointError(Exception):
    """No usable checkpoint, or one that fails verification."""


def save_checkpoint(directory: Path, updates: int, state: dict[str, Any], keep: int) -> Path:
    """Write `ckpt-<updates>.pt` atomically, point the manifest at it, prune old ones.

    On a full disk or an unwritable directory, raise CheckpointError and leave the previous
    checkpoints and the manifest exactly as they were.
    """
    path = directory / f"ckpt-{updates:010d}.pt"
    try:
        _save_atomic(path, state)
        entry = {"file": path.name, "updates": updates, "sha256": _sha256(path)}
        history = [entry] + [e for e in _read_manifest(directory) if e["file"] != path.name]
        _write_json_atomic(directory / MANIFEST, history[:keep])
    except OSError as exc:
        kept = _read_manifest(directory)
        last = kept[0]["file"] if kept else "none"
        raise CheckpointError(
            f"cannot write checkpoint {path} ({exc.strerror or exc}); last good checkpoint: {last}"
        ) from None
    _prune(directory, {e["file"] for e in history[:keep]})
    return path


def save_best(directory: Path, state: dict[str, Any]) -> Path:
    """Replace `best.pt` atomically (a crash leaves the previous best whole)."""
    path = directory / BEST
    try:
        _save_atomic(path, state)
    except OSError as exc:
        raise CheckpointError(f"cannot write {path} ({exc.strerror or exc})") from None
    return path


def _save_atomic(path: Path, state: dict[str, Any]) -> None:
    """torch.save to a temporary file, fsync, rename over `path`; on failure nothing changes
    (the temporary file is removed) and the OSError propagates."""
    tmp = path.with_suffix(".pt.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def load_best(directory: Path) -> dict[str, Any]:
    path = directory / BEST
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no best policy yet (written at an evaluation)") from None
    except Exception as exc:
        raise CheckpointError(f"{path}: unreadable ({type(exc).__name__}: {exc})"[:200]) from None


def load_latest(directory: Path) -> dict[str, Any]:
    """The newest checkpoint whose digest verifies; older ones are tried if the newest fails."""
    errors = []
    for entry in _read_manifest(directory):
        path = directory / entry["file"]
        try:
            if _sha256(path) != entry["sha256"]:
                raise CheckpointError("checksum mismatch")
            return torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # a missing, corrupt or disallowed file: try the older one
            errors.append(f"{path.name}: {type(exc).__name__}: {exc}"[:200])
    detail = "; ".join(errors) if errors else "none written yet"
    raise CheckpointError(f"{directory}: no usable checkpoint ({detail})")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_manifest(directory: Path) -> list[dict[str, Any]]:
    try:
        return json.loads((directory / MANIFEST).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return []


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_suffix(".json.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _prune(directory: Path, keep: set[str]) -> None:
    """Remove checkpoints no longer listed, and temporary files left by an interrupted write."""
    for path in directory.glob("ckpt-*.pt*"):
        if path.name not in keep:
            path.unlink(missing_ok=True)
