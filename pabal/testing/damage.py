"""Damaged checkpoint directories: what a crash, a full disk or a stray write leaves behind.

Each form damages a directory of at least two checkpoints in place. `DAMAGE` maps its name to
the function and to which checkpoint a resumed run must continue from: the newest, the one
before it, or none (nothing verifies, so a resume must refuse).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pabal.checkpoint import DIGEST, INDEX

NEWEST, PREVIOUS, NONE = 0, 1, None


def checkpoints(directory: Path) -> list[Path]:
    """The checkpoint files, newest first."""
    return sorted(directory.glob("ckpt-*.pt"), reverse=True)


def flip_byte(path: Path) -> None:
    """Invert one byte in the middle: a torch file then often still loads, with wrong weights,
    so only its digest tells."""
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _write_index(data: bytes) -> Callable[[Path], None]:
    def write(directory: Path) -> None:
        (directory / INDEX).write_bytes(data)

    return write


def _truncate_index(directory: Path) -> None:
    index = directory / INDEX
    index.write_bytes(index.read_bytes()[: index.stat().st_size // 2])


def _remove_index(directory: Path) -> None:
    (directory / INDEX).unlink()


def _remove_newest(directory: Path) -> None:
    checkpoints(directory)[0].unlink()


def _corrupt_newest(directory: Path) -> None:
    flip_byte(checkpoints(directory)[0])


def _corrupt_all(directory: Path) -> None:
    for path in checkpoints(directory):
        flip_byte(path)


def _truncate_all_without_records(directory: Path) -> None:
    """Every file cut short, and no digest to tell: only loading it does."""
    _remove_index(directory)
    for path in checkpoints(directory):
        path.write_bytes(path.read_bytes()[:100])
        path.with_name(path.name + DIGEST).unlink()


DAMAGE: dict[str, tuple[Callable[[Path], None], int | None]] = {
    "index missing": (_remove_index, NEWEST),
    "index truncated": (_truncate_index, NEWEST),
    "index not JSON": (_write_index(b'{"file": "x"'), NEWEST),
    "index not a list": (_write_index(b'{"file": "x"}'), NEWEST),
    "index not UTF-8": (_write_index(b'[{"file": "\xff"}]'), NEWEST),
    "index empty": (_write_index(b""), NEWEST),
    "index points at a missing file": (_remove_newest, PREVIOUS),
    "index points at a corrupt file": (_corrupt_newest, PREVIOUS),
    "every file corrupt": (_corrupt_all, NONE),
    "every file truncated, no index nor digests": (_truncate_all_without_records, NONE),
}
