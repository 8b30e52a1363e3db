"""Reading the files a user hands PABAL: every way one can be wrong is one printable line.

A path may name nothing, a directory, a file the user may not read, or bytes that are not
UTF-8 text; `read_bytes` and `read_text` say which, naming the path, as an `InputError`. Every
entry point prints an InputError (and its subclasses, such as `pabal.config.ConfigError`) as
one line and exits 2.
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """Bad input: a file or value given that cannot be used; one printable line."""


def read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None


def read_text(path: Path) -> str:
    """The file as UTF-8 text."""
    data = read_bytes(path)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
        ) from None
