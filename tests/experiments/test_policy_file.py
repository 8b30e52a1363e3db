"""Policy files: the actor alone, loaded without running pickled code, with its record."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from pabal.cli.pabal import main
from pabal.experiments.policy_file import PolicyFileError, read_policy
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer

from .helpers import tiny_policy, tiny_policy_file


def test_round_trip_keeps_the_mean_action(tmp_path):
    path = tiny_policy_file(tmp_path / "p.pt")
    loaded = read_policy(path)
    obs = np.random.default_rng(0).normal(size=56).astype(np.float32)
    with torch.no_grad():
        want = tiny_policy().mean_action(torch.from_numpy(obs)[None])[0].numpy()
    np.testing.assert_allclose(loaded.mean_action(obs), want, rtol=1e-6)
    assert loaded.trained == {"run": "tiny-0", "updates": 0}
    assert (tmp_path / "p.json").exists()


@pytest.mark.parametrize(
    "content, why",
    [
        (b"not a policy", "cannot read"),
        (pickle.dumps({"format": 1, "obs": print}, protocol=2), "cannot read"),
    ],
)
def test_foreign_files_are_refused(tmp_path, content, why):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(PolicyFileError, match=why):
        read_policy(path)


def test_wrong_weights_are_refused(tmp_path):
    path = tiny_policy_file(tmp_path / "p.pt")
    blob = torch.load(path, weights_only=True)
    blob["policy"] = blob["policy"][:-1]
    torch.save(blob, path)
    with pytest.raises(PolicyFileError, match="do not fit"):
        read_policy(path)


def test_missing_file(tmp_path):
    with pytest.raises(PolicyFileError, match="not found"):
        read_policy(tmp_path / "none.pt")


def test_export_from_a_run_directory(tiny, tmp_path, capsys):
    cfg = tiny()
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    run_dir.save_config(cfg)
    trainer = SingleProcessTrainer(cfg, run_dir)
    summary = trainer.run()
    trainer.close()
    out = tmp_path / "policy.pt"
    assert main(["export", str(cfg.run.dir / cfg.run.name), str(out)]) == 0
    printed = capsys.readouterr().out
    assert (
        f"the policy after {summary.updates} updates and {summary.env_steps} env steps" in printed
    )
    loaded = read_policy(out)
    want = trainer.model.flat["policy"].data.detach()
    got = torch.nn.utils.parameters_to_vector(loaded.policy.parameters())
    assert torch.equal(got, want)
    assert loaded.trained["updates"] == summary.updates
    assert loaded.trained["env"] == "Pendulum-v1"
    assert "budget" in loaded.trained["config_yaml"]
    beside = tmp_path / "policy.config.yaml"
    assert beside.read_text() == (cfg.run.dir / cfg.run.name / "config.yaml").read_text()


def test_export_without_checkpoint_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    assert main(["export", str(tmp_path / "run"), str(tmp_path / "p.pt")]) == 2
    assert "error" in capsys.readouterr().err


def test_errors_are_one_line(tmp_path):
    path = tmp_path / "pickled.pt"
    path.write_bytes(pickle.dumps({"format": 1, "obs": print}, protocol=2))
    with pytest.raises(PolicyFileError) as exc:
        read_policy(path)
    assert len(str(exc.value).splitlines()) == 1


@pytest.mark.parametrize("activation", ["gelu", "relu", "tanh", "elu", "silu"])
def test_numpy_mean_action_matches_torch(activation):
    from pabal.algo.networks import TanhGaussianPolicy
    from pabal.experiments.numpy_policy import NumpyPolicy

    torch.manual_seed(3)
    low, high = torch.tensor([-3.0, -0.7]), torch.tensor([3.0, 0.7])
    policy = TanhGaussianPolicy(56, low, high, layers=5, units=256, activation=activation)
    fast = NumpyPolicy.from_torch(policy)
    obs = np.random.default_rng(1).normal(scale=2.0, size=(64, 56)).astype(np.float32)
    with torch.no_grad():
        want = policy.mean_action(torch.from_numpy(obs)).numpy()
    got = np.stack([fast.mean_action(o) for o in obs])
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_export_best_takes_the_validation_best(tiny, tmp_path, capsys):
    cfg = tiny(eval={"interval_updates": 40})
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    run_dir.save_config(cfg)
    trainer = SingleProcessTrainer(cfg, run_dir)
    summary = trainer.run()
    trainer.close()
    scores = [e.score for e in summary.evaluations]
    assert len(scores) >= 3
    best = torch.load(run_dir.checkpoints / "best.pt", weights_only=True)
    assert best["score"] == max(scores)  # Pendulum has no outcomes: the score decides
    out = tmp_path / "best.pt"
    assert main(["export", str(run_dir.root), str(out), "--best"]) == 0
    # which checkpoint it is, and that the env steps are the whole run's, not the policy's
    assert (
        f"the validation best (0% success, score {max(scores):.1f}) at {best['version']} "
        f"updates, of {summary.updates} updates" in capsys.readouterr().out
    )
    loaded = read_policy(out)
    got = torch.nn.utils.parameters_to_vector(loaded.policy.parameters())
    assert torch.equal(got, best["policy"])
    assert loaded.trained["updates"] == best["version"]
    assert loaded.trained["trained_updates"] == summary.updates
    assert loaded.trained["selected"]["score"] == max(scores)


def test_a_policy_of_the_papers_state_reads_the_task_readings_prefix(tmp_path):
    loaded = read_policy(tiny_policy_file(tmp_path / "p.pt"))
    obs = np.random.default_rng(1).normal(size=57).astype(np.float32)
    assert loaded.fits(57) and loaded.fits(56) and not loaded.fits(55)
    np.testing.assert_array_equal(loaded.mean_action(obs), loaded.mean_action(obs[:56]))
