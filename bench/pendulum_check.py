"""Learning check: DSAC on Pendulum-v1 in single-process mode, with the paper's networks.

Trains configs/pendulum.yaml (20,000 env steps), prints the evaluation curve and writes it as a
PNG. Goal: evaluation return >= -200 within 20,000 env steps. About 5 minutes here.

    python bench/pendulum_check.py [--out runs/pendulum-check] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from rich.console import Console
from rich.table import Table

from pabal import metrics
from pabal.config import load_config
from pabal.plots import plot_eval_curve, read_metrics
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer

GOAL = -200.0
REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--out", type=Path, default=Path("runs/pendulum-check"))
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    overrides = [f"run.dir={args.out.parent}", f"run.name={args.out.name}", *args.overrides]
    cfg = load_config(REPO / "configs" / "pendulum.yaml", overrides)
    run_dir = RunDir(args.out, resume=False)
    run_dir.save_config(cfg)
    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    series = read_metrics(args.out)
    table = Table(title="Pendulum-v1 evaluation (mean action)")
    for col in ("env steps", "updates", "best 3 of 5", "mean of 5"):
        table.add_column(col, justify="right")
    for score, mean in zip(
        series[metrics.EVAL_SCORE], series[metrics.EVAL_RETURN_MEAN], strict=True
    ):
        table.add_row(f"{score[0]:,}", f"{score[1]:,}", f"{score[2]:.1f}", f"{mean[2]:.1f}")
    Console().print(table)
    first = next((s for s in series[metrics.EVAL_RETURN_MEAN] if s[2] >= GOAL), None)
    png = plot_eval_curve(args.out, args.out / "eval_curve.png", "DSAC on Pendulum-v1", GOAL)
    reached = f"at {first[0]:,} env steps" if first else "not reached"
    print(f"goal mean return >= {GOAL:g}: {reached}; {summary.env_steps:,} steps; plot {png}")


if __name__ == "__main__":
    main()
