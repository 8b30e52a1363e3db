"""The command line of a page rendered from the code (docs/configuration.md,
docs/architecture.md): print what it renders, or `--write` it, so a test can tell a stale page."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path


def main(
    module: str, what: str, out: Path, write: Callable[[Path], str], render: Callable[[], str],
    argv: list[str] | None,
) -> int:  # fmt: skip
    """`python -m MODULE [--write [PATH]]`: print `render()`, or `write(PATH)` (its line of
    what it wrote; ValueError or OSError: one line and exit 2)."""
    parser = argparse.ArgumentParser(prog=f"python -m {module}", description=f"Print {what}.")
    parser.add_argument(
        "--write",
        nargs="?",
        const=out,
        type=Path,
        metavar="PATH",
        help=f"write it into PATH (default {out}) instead of printing it",
    )
    args = parser.parse_args(argv)
    if args.write is None:
        sys.stdout.write(render())
        return 0
    try:
        print(write(args.write))
    except (OSError, ValueError) as exc:
        print(f"python -m {module}: error: {args.write}: {exc}", file=sys.stderr)
        return 2
    return 0
