"""Single-process mode end to end: training, checkpoints, resume, determinism, Ctrl-C."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time

import pytest
import torch

from pabal.checkpoint import load_latest
from pabal.cli.launch import main
from pabal.config import ConfigError, dump_config
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer


def train(cfg, resume=False):
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=resume)
    run_dir.save_config(cfg)
    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        return trainer.run(), trainer
    finally:
        trainer.close()


def metric_rows(cfg) -> list[tuple[str, ...]]:
    with open(cfg.run.dir / cfg.run.name / "metrics.csv") as f:
        return [tuple(row[1:]) for row in csv.reader(f)][1:]  # drop wall time


def test_trains_and_writes_run_directory(tiny):
    cfg = tiny()
    summary, trainer = train(cfg)
    root = cfg.run.dir / cfg.run.name
    assert summary.env_steps == 300 and summary.updates > 100
    assert (root / "config.yaml").read_text() == dump_config(cfg)
    names = {row[2] for row in metric_rows(cfg)}
    assert {"actor/episode_return", "learner/critic_loss", "eval/score", "buffer/size"} <= names
    state = load_latest(root / "checkpoints")
    assert state["owner"]["version"] == summary.updates
    weights = state["owner"]["weights"]
    assert torch.equal(weights["policy"], trainer.model.flat["policy"].data.detach())
    assert summary.evaluations[-1].version == summary.updates
    refused = {k: v for k, v in trainer.transport.counters().items() if "rejected" in k}
    assert trainer.transport.scope is not None and not refused  # the roles send what they may


def test_same_seed_same_metrics(tmp_path, tiny):
    a = tiny(run={"name": "a"})
    b = tiny(run={"name": "b"})
    train(a)
    train(b)
    assert metric_rows(a) == metric_rows(b)


def test_different_seed_different_metrics(tiny):
    a = tiny(run={"name": "a"})
    b = tiny(run={"name": "b", "seed": 1})
    train(a)
    train(b)
    assert metric_rows(a) != metric_rows(b)


def test_resume_continues_counters_optimizer_and_schedule(tiny):
    cfg = tiny(budget={"env_steps": 200}, algo={"actor_lr": {"start": 1e-3, "end": 1e-5}})
    first, trainer = train(cfg)
    opt_state = trainer.owner.optimizer.state_dict()
    alpha = trainer.model.alpha.item()
    longer = cfg.model_copy(update={"budget": cfg.budget.model_copy(update={"env_steps": 400})})
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=True)
    resumed = SingleProcessTrainer(longer, run_dir)
    assert resumed.owner.version == first.updates
    assert resumed.actor.env_steps == first.env_steps
    assert resumed.model.alpha.item() == pytest.approx(alpha)
    restored = resumed.owner.optimizer.state_dict()
    assert restored["updates"] == opt_state["updates"]
    exp_avg = restored["optimizers"]["critic"]["state"][0]["exp_avg"]
    assert torch.equal(exp_avg, opt_state["optimizers"]["critic"]["state"][0]["exp_avg"])
    summary = resumed.run()
    resumed.close()
    assert summary.env_steps == 400 and summary.updates > first.updates


def test_existing_run_needs_resume(tiny):
    cfg = tiny(budget={"env_steps": 100})
    train(cfg)
    with pytest.raises(ConfigError, match="--resume"):
        RunDir(cfg.run.dir / cfg.run.name, resume=False)


def test_ctrl_c_writes_final_checkpoint(tiny, monkeypatch):
    cfg = tiny(budget={"env_steps": 10_000})
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    trainer = SingleProcessTrainer(cfg, run_dir)
    real_step = trainer.actor.step

    def step_then_interrupt():
        if trainer.actor.env_steps == 150:
            raise KeyboardInterrupt
        return real_step()

    monkeypatch.setattr(trainer.actor, "step", step_then_interrupt)
    summary = trainer.run()
    trainer.close()
    assert summary.interrupted and summary.env_steps == 150
    assert load_latest(run_dir.checkpoints)["owner"]["version"] == summary.updates


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_with_a_final_checkpoint(tmp_path, tiny, signum):
    """`kill` (or a scheduler's preemption) stops single-process mode as Ctrl-C does, also when
    the process was started with SIGINT ignored (as `nohup cmd &` from a script does)."""
    cfg = tiny(budget={"env_steps": 10**7}, eval={"interval_updates": 10**6})
    path = tmp_path / "cfg.yaml"
    path.write_text(dump_config(cfg))
    metrics = cfg.run.dir / cfg.run.name / "metrics.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pabal.cli.launch", str(path)],
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (
            not metrics.exists() or "learner/" not in metrics.read_text()
        ):
            time.sleep(0.2)
        proc.send_signal(signum)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 130
    finally:
        proc.kill()
    last = out.strip().splitlines()[-1]  # stdout is a pipe, not a terminal
    assert last.startswith("interrupted: ") and "; no evaluation ran; run directory" in last, last
    log = (cfg.run.dir / cfg.run.name / "train.log").read_text()
    assert "interrupted: writing a final checkpoint" in log
    state = load_latest(cfg.run.dir / cfg.run.name / "checkpoints")
    assert state["owner"]["version"] > 0


def test_cli_trains_and_resumes(tmp_path, tiny, capsys):
    cfg = tiny(budget={"env_steps": 120})
    path = tmp_path / "cfg.yaml"
    path.write_text(dump_config(cfg))
    assert main([str(path)]) == 0
    assert main([str(path)]) == 2  # the run exists: refuses to overwrite
    capsys.readouterr()
    assert main([str(path), "--resume", "--set", "budget.env_steps=300"]) == 0
    state = load_latest(cfg.run.dir / cfg.run.name / "checkpoints")
    assert state["actor"]["env_steps"] == 300
    last = capsys.readouterr().out.strip().splitlines()[-1]
    scores = [(r[1], float(r[3])) for r in metric_rows(cfg) if r[2] == "eval/score"]
    final, best = scores[-1], max(scores, key=lambda s: s[1])
    assert len(scores) >= 2 and last.startswith("done: 300 env steps, "), last
    assert f"; final eval score {final[1]:.2f}, mean " in last, last
    assert (
        f" at updates {int(final[0]):,} ({len(scores)} in all; best {best[1]:.2f} at "
        f"{int(best[0]):,}); run directory" in last
    ), last


def test_restarted_owner_outranks_its_former_self():
    """After a restart from an older checkpoint, receivers still take the owner's weights."""
    from pabal.algo.dsac import DSACModel
    from pabal.config import AlgoConfig
    from pabal.messages import WeightsMessage
    from pabal.roles.learner import LearnerRole
    from pabal.transport.base import Channel
    from pabal.transport.inproc import InProcTransport

    cfg = AlgoConfig(hidden_layers=1, hidden_units=8)
    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    transport = InProcTransport()
    model = DSACModel(3, low, high, cfg)
    learner = LearnerRole(0, model, transport, num_buffers=1, batch_size=4, seed=0)
    groups = {g: w.numpy().copy() for g, w in model.weights().items()}
    transport.publish(Channel.WEIGHTS, WeightsMessage(1, 500, groups), 0)
    learner.update()
    assert (model.incarnation, model.version) == (1, 500)
    transport.publish(Channel.WEIGHTS, WeightsMessage(1, 400, groups), 0)
    learner.update()
    assert model.version == 500  # an older version of the same life is ignored
    transport.publish(Channel.WEIGHTS, WeightsMessage(2, 300, groups), 0)
    learner.update()
    assert (model.incarnation, model.version) == (2, 300)  # a new life wins, at a lower version


class FlakyPendulum(__import__("gymnasium").Wrapper):
    """Pendulum whose simulator 'crashes' on its 30th step."""

    made = 0

    def __init__(self):
        import gymnasium

        super().__init__(gymnasium.make("Pendulum-v1"))
        FlakyPendulum.made += 1
        self.steps = 0

    def step(self, action):
        self.steps += 1
        if self.steps == 30 and FlakyPendulum.made == 1:
            raise RuntimeError("simulation died")
        return self.env.step(action)


def test_actor_rebuilds_its_env_after_a_failure():
    from pabal.algo.networks import TanhGaussianPolicy
    from pabal.roles.actor import ActorRole
    from pabal.transport.base import Channel
    from pabal.transport.inproc import InProcTransport

    FlakyPendulum.made = 0
    transport = InProcTransport()
    chunks = transport.subscribe(Channel.TRANSITIONS, 0)
    episodes = transport.subscribe(Channel.EPISODES)
    policy = TanhGaussianPolicy(3, torch.tensor([-2.0]), torch.tensor([2.0]), 1, 8, "relu")
    actor = ActorRole(
        0,
        FlakyPendulum(),
        policy,
        transport,
        num_buffers=1,
        chunk_size=1000,
        warmup_steps=10**6,
        seed=0,
        make_env=FlakyPendulum,
    )
    for _ in range(100):
        actor.step()
    actor.flush()
    assert actor.env_failures == 1 and FlakyPendulum.made == 2
    sent = sum(len(c) for c in chunks.drain())
    assert actor.env_steps == 99 and sent == 99 - 29  # the broken episode's 29 steps are gone
    assert episodes.drain() == []
