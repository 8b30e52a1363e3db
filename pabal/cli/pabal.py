"""`pabal`: the paper's experiments on trained policies.

  pabal eval     Table 3: outcome rates with 95% intervals per method, beside the paper's ones
  pabal demo     one shielded episode: snapshots, and the states and actions over time
  pabal replay   one trial of a `pabal eval` run again, as an animation
  pabal curves   training curves over seeds (mean and 95% band) from run directories
  pabal export   a run's latest checkpoint as a small policy file (the actor only)

Exit codes: 0 done, 1 failed, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pabal.inputs import InputError

EXIT_BAD_INPUT = 2

# Subcommand -> module with add_arguments(parser) and run(args) -> exit code; imported on use.
COMMANDS = {
    "eval": "pabal.experiments.evaluate",
    "demo": "pabal.experiments.demo",
    "replay": "pabal.experiments.replay",
    "curves": "pabal.experiments.curves",
    "export": "pabal.experiments.policy_file",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="pabal", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    for name, module in COMMANDS.items():
        line = _help_line(name)
        cmd = sub.add_parser(name, help=line.replace("%", "%%"), description=line)
        if argv and argv[0] == name:
            importlib.import_module(module).add_arguments(cmd)
    args = parser.parse_args(argv)
    try:
        return importlib.import_module(COMMANDS[args.command]).run(args)
    except InputError as exc:  # a file that cannot be read as what it should be
        print(f"pabal {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _help_line(name: str) -> str:
    line = next(ln for ln in __doc__.splitlines() if ln.strip().startswith(f"pabal {name}"))
    return line.split(name, 1)[1].strip()


if __name__ == "__main__":
    sys.exit(main())
