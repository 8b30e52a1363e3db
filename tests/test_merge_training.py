"""DSAC trains on the real SUMO merge env in single-process mode, and evaluates over TraCI."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pabal.checkpoint import load_latest
from pabal.config import load_config
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer
from pabal.testing.tensorboard import mismatches, tensorboard_scalars

pytestmark = pytest.mark.sumo
REPO = Path(__file__).resolve().parents[1]


def test_merge_env_single_process_training(tmp_path):
    cfg = load_config(
        REPO / "configs" / "merge.yaml",
        [
            f"run.dir={tmp_path}",
            "run.progress=false",
            "algo.hidden_layers=1",
            "algo.hidden_units=32",
            "algo.batch_size=32",
            "buffer.min_fill=100",
            "buffer.warmup_steps=100",
            "buffer.samples_per_insert=32",
            "eval.interval_updates=100",
            "eval.episodes=2",
            "eval.best_of=1",
            "budget.env_steps=400",
        ],
    )
    run_dir = RunDir(tmp_path / cfg.run.name, resume=False)
    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    assert summary.env_steps == 400 and summary.updates >= 250 and summary.episodes >= 1
    assert trainer.actor.env.observation_space.shape == (57,)
    outcomes = {o for e in summary.evaluations for o in e.outcomes}
    allowed = {"success", "collision", "off_road", "accel_lane_end", "timeout"}
    assert outcomes and outcomes <= allowed, outcomes
    metrics = (tmp_path / cfg.run.name / "metrics.csv").read_text()
    assert "eval/score" in metrics and "_rate" in metrics
    root = tmp_path / cfg.run.name
    assert mismatches(root) == []  # TensorBoard holds what metrics.csv holds
    rates = {t for t in tensorboard_scalars(root / "tb") if t.startswith("eval/") and "rate" in t}
    assert rates and rates <= {f"eval/{o}_rate" for o in allowed}, rates
    state = load_latest(tmp_path / cfg.run.name / "checkpoints")
    assert all(torch.isfinite(w).all() for w in state["owner"]["weights"].values())


def test_actor_survives_a_killed_simulation():
    """Close libsumo behind the env's back mid-episode: the actor rebuilds and carries on."""
    import libsumo

    from pabal.builder import build_actor, make_env
    from pabal.transport.base import Channel
    from pabal.transport.inproc import InProcTransport

    cfg = load_config(REPO / "configs" / "merge.yaml", ["algo.hidden_layers=1"])
    transport = InProcTransport()
    chunks = transport.subscribe(Channel.TRANSITIONS, 0)
    actor = build_actor(cfg, 0, make_env(cfg.env), transport, num_buffers=1)
    try:
        for _ in range(5):
            actor.step()
        libsumo.close()
        for _ in range(20):
            actor.step()
        assert actor.env_failures == 1 and actor.env_steps == 24
        actor.flush()
        assert sum(len(c) for c in chunks.drain()) >= 19  # the new episode's steps arrive
    finally:
        actor.env.close()
