"""Atomic, verifiable checkpoints that load without executing pickled code.

A checkpoint `ckpt-<updates>.pt` is a `torch.save` of tensors and plain containers. It is
written to a temporary file and fsynced; its SHA-256 goes to `ckpt-<updates>.pt.sha256`; then
it is renamed into place and listed, with the digest, in the index `latest.json` (each file
written the same way). Every checkpoint file so carries its own digest, and the index is not
the only truth: a missing or damaged index is rebuilt from the files themselves (`recover`).
Loading checks the digests and uses `weights_only=True`, so a half-written or tampered file is
never taken for the latest and no pickled code runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

# torch is imported where a checkpoint is written or loaded: readers of the index alone
# (pabal-monitor, the run directory) stay light.

INDEX = "latest.json"
BEST = "best.pt"  # the policy that did best on the validation scenes (written by the evaluator)
DIGEST = ".sha256"  # suffix of a checkpoint's digest file
CHECKPOINT_NAME = re.compile(r"ckpt-(\d+)\.pt")
SHA256 = re.compile(r"[0-9a-f]{64}")
MISSING = "is missing"  # what `read_index` says of an index never written


class CheckpointError(Exception):
    """No usable checkpoint, or one that fails verification; one printable line."""


class NoCheckpoint(CheckpointError):
    """Nothing written yet: no checkpoint file and no index."""


@dataclass(frozen=True)
class Entry:
    """One checkpoint, as the index lists it."""

    file: str
    updates: int
    sha256: str


@dataclass(frozen=True)
class Recovery:
    """What a resumed run continues from, and what `recover` found wrong on the way."""

    entry: Entry
    problems: tuple[str, ...]  # the index's and each checkpoint's that did not verify
    rebuilt: bool  # the index was rewritten to list the checkpoints that verify

    def describe(self) -> str:
        """One line: where the run continues, and why not from the index's newest."""
        where = f"resuming from {self.entry.file} (updates {self.entry.updates:,})"
        found = f": {'; '.join(self.problems)}" if self.problems else ""
        rebuilt = f"; rewrote {INDEX} from the checkpoints that verify" if self.rebuilt else ""
        return where + found + rebuilt


def save_checkpoint(directory: Path, updates: int, state: dict[str, Any], keep: int) -> Path:
    """Write `ckpt-<updates>.pt` atomically, list it first in the index, and keep the `keep`
    newest listed checkpoints.

    A save whose index could not be read removes nothing: the new index lists every checkpoint
    that verifies, and retention resumes at the next save. On a full disk or an unwritable
    directory, raise CheckpointError and leave the previous checkpoints and the index exactly
    as they were.
    """
    path = directory / f"ckpt-{updates:010d}.pt"
    try:
        entry = Entry(path.name, updates, _save_atomic(path, state))
        listed, damage = read_index(directory)
        known = {entry.file} | {e.file for e in listed}
        history = _newest_first([entry, *listed, *_verified(directory, listed, known)[0]])
        kept = history[:keep] if damage is None else history
        _write_json_atomic(directory / INDEX, [asdict(e) for e in kept])
    except OSError as exc:
        listed, _ = read_index(directory)
        last = listed[0].file if listed else "none"
        raise CheckpointError(
            f"cannot write checkpoint {path} ({exc.strerror or exc}); last good checkpoint: {last}"
        ) from None
    if damage is None:
        _prune(directory, history[keep:])
    return path


def save_best(directory: Path, state: dict[str, Any]) -> Path:
    """Replace `best.pt` atomically, with its digest (a crash leaves the previous best whole)."""
    return save_verified(directory / BEST, state)


def save_verified(path: Path, state: dict[str, Any]) -> Path:
    """Replace `path` atomically with `state` (tensors and plain containers), its digest
    beside it: a crash leaves the previous file whole."""
    try:
        _save_atomic(path, state)
    except OSError as exc:
        raise CheckpointError(f"cannot write {path} ({exc.strerror or exc})") from None
    return path


def load_verified(path: Path) -> dict[str, Any]:
    """A file `save_verified` wrote, checked against its digest and loaded in full."""
    recorded = _read_digest(path)
    try:
        return _verify(path, set() if recorded is None else {recorded})[0]
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None


def _save_atomic(path: Path, state: dict[str, Any]) -> str:
    """torch.save to a temporary file, fsync, write its digest beside it, rename over `path`;
    on failure nothing changes (the temporary file is removed) and the OSError propagates.
    Returns the SHA-256."""
    import torch

    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        digest = _sha256(tmp)
        _write_atomic(_digest_path(path), digest.encode() + b"\n")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return digest


def load_best(directory: Path) -> dict[str, Any]:
    """`best.pt`, checked against the digest written beside it as a checkpoint is."""
    path = directory / BEST
    if not path.exists():
        raise CheckpointError(f"{path}: no best policy yet (written at an evaluation)")
    return load_verified(path)


def load_latest(directory: Path) -> dict[str, Any]:
    """The newest checkpoint that verifies, listed in the index or not; older ones are tried
    when the newest fails. Raises NoCheckpoint when nothing was written, CheckpointError
    naming what was found when nothing verifies."""
    listed, damage = read_index(directory)
    errors = [] if damage in (None, MISSING) else [f"{INDEX} {damage}"]
    for name, digests in _candidates(directory, listed):
        try:
            return _verify(directory / name, digests)[0]
        except CheckpointError as exc:
            errors.append(f"{name}: {exc}")
    if not errors:
        raise NoCheckpoint(f"{directory}: no checkpoint yet")
    raise CheckpointError(f"{directory}: no usable checkpoint ({'; '.join(errors)})")


def recover(directory: Path) -> Recovery:
    """Verify every checkpoint in `directory` (its digests and a full load), rewrite the index
    to list exactly those that verify, newest first, when it did not, and name the newest.

    Raises NoCheckpoint when nothing was written, CheckpointError naming what was found when
    nothing verifies (the directory is then left as it was).
    """
    listed, damage = read_index(directory)
    valid, failures = _verified(directory, listed, exclude=set())
    index = [] if damage is None else [f"{INDEX} {damage}"]
    if not valid:
        if damage == MISSING and not failures:
            raise NoCheckpoint(f"{directory}: no checkpoint yet")
        raise CheckpointError(
            f"{directory}: no checkpoint verifies ({'; '.join(index + failures)})"
        )
    unlisted = [f"{e.file} was not listed" for e in valid if damage is None and e not in listed]
    if valid != listed:
        _write_json_atomic(directory / INDEX, [asdict(e) for e in valid])
    return Recovery(valid[0], tuple(index + failures + unlisted), rebuilt=valid != listed)


def read_index(directory: Path) -> tuple[list[Entry], str | None]:
    """The index's entries, and what is wrong with it (None: it is whole; its entries are then
    well-formed, not necessarily present or intact)."""
    try:
        data = json.loads((directory / INDEX).read_bytes())
    except FileNotFoundError:
        return [], MISSING
    except OSError as exc:
        return [], f"cannot be read ({exc.strerror})"
    except ValueError:  # also bytes that are not UTF-8
        return [], "is not valid JSON"
    entries = [_entry(item) for item in data] if isinstance(data, list) else [None]
    if not entries:
        return [], "lists no checkpoint"
    if None in entries:
        return [], "is not a list of checkpoints"
    return entries, None  # type: ignore[return-value]


def _entry(item: Any) -> Entry | None:
    """An index entry, or None when `item` is not one (an odd type, name or digest)."""
    if not isinstance(item, dict):
        return None
    name, updates, digest = item.get("file"), item.get("updates"), item.get("sha256")
    if not (isinstance(name, str) and CHECKPOINT_NAME.fullmatch(name)):
        return None
    if type(updates) is not int or not (isinstance(digest, str) and SHA256.fullmatch(digest)):
        return None
    return Entry(name, updates, digest)


def _candidates(directory: Path, listed: list[Entry]) -> list[tuple[str, set[str]]]:
    """Every checkpoint the index lists or the directory holds, newest first, with the
    digests recorded for it (the index's and its digest file's)."""
    digests: dict[str, set[str]] = {}
    for e in listed:
        digests.setdefault(e.file, set()).add(e.sha256)
    for path in _files(directory):
        digests.setdefault(path.name, set())
    for name, known in digests.items():
        recorded = _read_digest(directory / name)
        if recorded is not None:
            known.add(recorded)
    return sorted(digests.items(), key=lambda item: _updates(item[0]), reverse=True)


def _verify(path: Path, digests: set[str]) -> tuple[dict[str, Any], str]:
    """The checkpoint at `path` and its digest, if it matches every digest recorded for it
    and loads."""
    import torch

    if not path.is_file():
        raise CheckpointError("missing")
    try:
        actual = _sha256(path)
    except OSError as exc:
        raise CheckpointError(f"cannot be read ({exc.strerror})") from None
    if any(d != actual for d in digests):
        raise CheckpointError("checksum mismatch")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt or disallowed file
        raise CheckpointError(f"does not load ({_reason(exc)})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"holds a {type(state).__name__}, not a checkpoint")
    return state, actual


def _verified(
    directory: Path, listed: list[Entry], exclude: set[str]
) -> tuple[list[Entry], list[str]]:
    """The checkpoints of the index and the directory that verify, newest first, and why the
    others do not; those named in `exclude` left out. For a save: after an index that could
    not be read, every file; otherwise one a crash left between its rename and the index."""
    found, failures = [], []
    for name, digests in _candidates(directory, listed):
        if name in exclude:
            continue
        try:
            found.append(Entry(name, _updates(name), _verify(directory / name, digests)[1]))
        except CheckpointError as exc:
            failures.append(f"{name}: {exc}")
    return found, failures


def _newest_first(entries: list[Entry]) -> list[Entry]:
    """One entry per file (the first given), by updates, newest first."""
    unique: dict[str, Entry] = {}
    for e in entries:
        unique.setdefault(e.file, e)
    return sorted(unique.values(), key=lambda e: e.updates, reverse=True)


def _files(directory: Path) -> list[Path]:
    return [p for p in directory.glob("ckpt-*.pt") if CHECKPOINT_NAME.fullmatch(p.name)]


def _updates(name: str) -> int:
    match = CHECKPOINT_NAME.fullmatch(name)
    assert match is not None  # names are checked where they are read
    return int(match.group(1))


def _digest_path(path: Path) -> Path:
    return path.with_name(path.name + DIGEST)


def _read_digest(path: Path) -> str | None:
    """The digest written beside a checkpoint (None: none was; checkpoints written before
    digest files were are checked by the index's digest and a full load); a digest file that
    is not one reads as a digest no file has."""
    try:
        text = _digest_path(path).read_bytes().decode("ascii", "replace").strip()
    except FileNotFoundError:
        return None
    except OSError:
        return ""
    return text if SHA256.fullmatch(text) else ""


def _reason(exc: Exception) -> str:
    """The exception's type and first sentence, at most about a line's worth."""
    text = " ".join(str(exc).split()).split(". ")[0][:100]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _write_json_atomic(path: Path, data: Any) -> None:
    _write_atomic(path, json.dumps(data, indent=1).encode())


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _prune(directory: Path, dropped: list[Entry]) -> None:
    """Remove the checkpoints retention dropped from a whole index, with their digest files,
    and temporary files left by an interrupted write."""
    for e in dropped:
        (directory / e.file).unlink(missing_ok=True)
        _digest_path(directory / e.file).unlink(missing_ok=True)
    for path in directory.glob("ckpt-*.tmp"):
        path.unlink(missing_ok=True)
