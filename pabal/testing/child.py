"""`python -m pabal.testing.child [--sleep S] [--exit N] [--restarts R]`: a stand-in worker for
supervisor and fork-server tests; prints its pid and parent, sleeps, exits with N."""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sleep", type=float, default=0.0)
    parser.add_argument("--exit", type=int, default=0)
    parser.add_argument("--restarts", type=int, default=0)
    args = parser.parse_args(argv)
    print(f"child pid={os.getpid()} ppid={os.getppid()} restarts={args.restarts}", flush=True)
    time.sleep(args.sleep)
    return args.exit


if __name__ == "__main__":
    sys.exit(main())
