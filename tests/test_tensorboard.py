"""TensorBoard events: the same scalars as metrics.csv, by updates and by env steps, read back
with TensorBoard's own reader (the cluster and the merge env are checked in test_cluster.py and
test_merge_training.py)."""

from __future__ import annotations

import pytest

from pabal.rundir import BY_ENV_STEPS, RunDir
from pabal.single import SingleProcessTrainer
from pabal.testing.tensorboard import mismatches, tensorboard_scalars

pytest.importorskip("tensorboard")


def test_a_single_process_run_writes_every_metric_to_tensorboard(tiny):
    cfg = tiny()
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        trainer.run()
    finally:
        trainer.close()
    root = cfg.run.dir / cfg.run.name
    assert mismatches(root) == []
    scalars = tensorboard_scalars(root / "tb")
    assert "eval/score" in scalars and f"{BY_ENV_STEPS}/eval/score" in scalars
    assert "learner/critic_loss" in scalars and "actor/episode_return" in scalars


def test_a_difference_is_found(tiny):
    """The comparison itself can fail: a metric missing from the events is named."""
    cfg = tiny(budget={"env_steps": 100})
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    run_dir.write_metrics(5, 1, {"learner/alpha": 0.5})
    run_dir.close()
    root = cfg.run.dir / cfg.run.name
    with open(root / "metrics.csv", "a") as f:
        f.write("1.0,6,2,learner/entropy,0.25\n")  # written behind TensorBoard's back
    assert any("learner/entropy" in p for p in mismatches(root))
