"""Discounted returns of scripted drivers under both reward readings (docs/env.md, "Reward").

    python bench/bench_reward.py --scenes 32

Prints one markdown table: per driver and reading (with and without r_safe), the mean
discounted return (gamma 0.99) over the scenes where the driver ended as its name says, and
in how many scenes that was.
"""

from __future__ import annotations

import argparse

import pabal.env  # noqa: F401  (registers the env)
from pabal.testing.scripted import INTENDED, ranking


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--scenes", type=int, default=32, help="scenes per driver (seeds 100 up)")
    parser.add_argument("--density", default="medium")
    args = parser.parse_args()
    scenes = range(100, 100 + args.scenes)
    columns = [(r, s) for r in ("task", "paper") for s in (True, False)]
    tables = {c: ranking(c[0], c[1], scenes, args.density) for c in columns}
    head = " | ".join(f"{r}, {'with' if s else 'without'} r_safe" for r, s in columns)
    print(f"| driver (outcome) | {head} |")
    print("|---" * (len(columns) + 1) + "|")
    for name, outcome in INTENDED.items():
        cells = " | ".join(f"{tables[c][name][0]:.0f} ({tables[c][name][1]})" for c in columns)
        print(f"| {name} ({outcome}) | {cells} |")


if __name__ == "__main__":
    main()
