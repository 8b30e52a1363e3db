"""`pabal-launch --resume` cannot lose a run: a damaged checkpoint directory resumes from its
newest valid checkpoint, or is refused in one line; a fresh start moves the old run aside."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from conftest import tiny_config

from pabal.checkpoint import load_latest
from pabal.cli.launch import main
from pabal.config import dump_config
from pabal.rundir import RunDir
from pabal.testing.damage import DAMAGE, NONE, checkpoints

# Five kept, so that every checkpoint of the first run must still be there after a resume.
KEEP = 5


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, list[int]]:
    """A finished single-process run with three checkpoints, and their versions, newest first."""
    base = tmp_path_factory.mktemp("trained")
    cfg = tiny_config(base / "runs", run={"keep_checkpoints": KEEP})
    path = base / "cfg.yaml"
    path.write_text(dump_config(cfg))
    assert main([str(path)]) == 0
    directory = cfg.run.dir / cfg.run.name / "checkpoints"
    versions = [load_version(p) for p in checkpoints(directory)]
    assert len(versions) == 3, versions
    return base, versions


def load_version(path: Path) -> int:
    import torch

    return int(torch.load(path, weights_only=True)["owner"]["version"])


def copy_of(trained: tuple[Path, list[int]], tmp_path: Path) -> tuple[list[str], Path]:
    """A copy of the trained run, and the command line that names it."""
    base, _ = trained
    shutil.copytree(base / "runs", tmp_path / "runs")
    argv = [str(base / "cfg.yaml"), "--set", f"run.dir={tmp_path / 'runs'}"]
    return argv, tmp_path / "runs" / "tiny"


def files(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


@pytest.mark.parametrize(("damage", "resumes_from"), DAMAGE.values(), ids=DAMAGE.keys())
def test_a_damaged_run_resumes_from_its_newest_valid_checkpoint_or_is_refused(
    trained, tmp_path, capsys, damage, resumes_from
):
    argv, root = copy_of(trained, tmp_path)
    damage(root / "checkpoints")
    before = files(root / "checkpoints")
    code = main([*argv, "--resume", "--set", "budget.env_steps=400"])  # 64 refill the buffer
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    if resumes_from is NONE:
        assert code == 2
        assert "no checkpoint verifies" in lines[0] and "--fresh" in lines[0], lines[0]
        assert files(root / "checkpoints") == before  # nothing deleted, nothing rewritten
        return
    version = trained[1][resumes_from]
    assert code == 0, err
    assert f"resuming from ckpt-{version:010d}.pt" in lines[0], lines[0]
    assert f"owner: resumed from checkpoint at version {version}" in out
    after = files(root / "checkpoints")
    kept = {n: b for n, b in before.items() if n.startswith("ckpt-") and n in after}
    assert all(after[n] == b for n, b in kept.items())
    assert set(before) - set(after) <= {"latest.json"}  # every checkpoint still there
    assert load_latest(root / "checkpoints")["actor"]["env_steps"] == 400  # and it went on


def test_a_whole_run_resumes_without_a_word_about_checkpoints(trained, tmp_path, capsys):
    argv, _ = copy_of(trained, tmp_path)
    assert main([*argv, "--resume", "--set", "budget.env_steps=400"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and f"resumed from checkpoint at version {trained[1][0]}" in out


def test_fresh_moves_the_old_run_aside_and_starts_over(trained, tmp_path, capsys):
    argv, root = copy_of(trained, tmp_path)
    DAMAGE["every file corrupt"][0](root / "checkpoints")
    before = files(root / "checkpoints")
    assert main([*argv, "--resume"]) == 2
    assert main([*argv, "--fresh", "--set", "budget.env_steps=100"]) == 0
    err = capsys.readouterr().err
    aside = root.with_name("tiny.old-1")
    assert f"{root} held a run: moved to {aside}" in err
    assert files(aside / "checkpoints") == before
    assert load_latest(root / "checkpoints")["actor"]["env_steps"] == 100


def test_a_new_run_over_checkpoints_without_an_index_is_refused(trained, tmp_path, capsys):
    argv, root = copy_of(trained, tmp_path)
    (root / "checkpoints" / "latest.json").unlink()
    assert main(argv) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_resume_of_a_run_stopped_before_its_first_checkpoint_starts_it(tiny, tmp_path, capsys):
    """What `make curves` does with a run killed before its first checkpoint."""
    cfg = tiny(budget={"env_steps": 100})
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    run_dir.save_config(cfg)
    run_dir.close()
    path = tmp_path / "cfg.yaml"
    path.write_text(dump_config(cfg))
    assert main([str(path), "--resume"]) == 0
    assert "no checkpoint yet (stopped before its first): starting at updates 0" in (
        capsys.readouterr().err
    )
    assert load_latest(run_dir.checkpoints)["actor"]["env_steps"] == 100
