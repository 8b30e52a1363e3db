"""Training-curve plots from a run directory's metrics.csv (matplotlib, no display needed)."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from pabal import metrics


def read_metrics(run_dir: Path) -> dict[str, list[tuple[int, int, float]]]:
    """name -> [(env_steps, updates, value)] in file order."""
    series: dict[str, list[tuple[int, int, float]]] = defaultdict(list)
    with open(run_dir / "metrics.csv", newline="") as f:
        for row in csv.DictReader(f):
            series[row["name"]].append(
                (int(row["env_steps"]), int(row["updates"]), float(row["value"]))
            )
    return series


def plot_eval_curve(run_dir: Path, out: Path, title: str, goal: float | None = None) -> Path:
    """Evaluation score (best k of n) and mean return against env steps."""
    series = read_metrics(run_dir)
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, label in (
        (metrics.EVAL_SCORE, "best 3 of 5"),
        (metrics.EVAL_RETURN_MEAN, "mean of 5"),
    ):
        points = series.get(name, [])
        ax.plot([p[0] for p in points], [p[2] for p in points], marker="o", ms=3, label=label)
    if goal is not None:
        ax.axhline(goal, color="grey", ls="--", lw=1, label=f"goal {goal:g}")
    ax.set_xlabel("env steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
