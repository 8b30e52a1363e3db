"""`deploy/slurm.sbatch` under a real Slurm (pabal.testing.slurm: slurmctld and three slurmd,
each node in its own network namespace): a job trains to its budget across the three nodes;
`scancel --signal=INT` stops a second mid-run with a final checkpoint, and a resubmission with
`PABAL_ARGS=--resume` continues from it to a new budget.

Installs Debian's Slurm when it is missing; skips, saying why, only where Slurm cannot be
installed or started (no root, no apt, no namespaces).
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import pytest
import yaml

from pabal.testing.configs import tiny_cluster
from pabal.testing.slurm import LocalSlurm, SlurmUnavailable
from pabal.testing.soak import checkpoint_version

REPO = Path(__file__).resolve().parents[2]
SBATCH = REPO / "deploy" / "slurm.sbatch"
# deploy/slurm.sbatch's default PABAL_NODES, in SLURM_NODEID order; the first is the leader.
NODES = ("learner-host", "actor-host-1", "actor-host-2")

pytestmark = [pytest.mark.slow, pytest.mark.zenoh]


def cluster_file(tmp: Path) -> Path:
    """Pendulum on three nodes; the endpoints are the batch script's. No periodic checkpoint,
    so any checkpoint of an interrupted run is its final one."""
    cfg = tiny_cluster(
        "slurm-a",
        "tcp/127.0.0.1:7447",
        300,
        run={"dir": str(tmp / "runs"), "checkpoint_interval_updates": 1_000_000},
        buffer={"samples_per_insert": 1, "ratio_tolerance": 3200},
        topology={"actors": 2},
        cluster={
            "nodes": [
                {"name": NODES[0], "roles": ["owner", "evaluator", "buffer:*", "learner:*"]},
                {"name": NODES[1], "roles": ["actor:0"]},
                {"name": NODES[2], "roles": ["actor:1"]},
            ]
        },
    )
    path = tmp / "cluster.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    root = tmp_path_factory.mktemp("slurm")
    cluster = LocalSlurm(root)
    try:
        cluster.start()
    except SlurmUnavailable as exc:
        cluster.stop()
        pytest.skip(f"Slurm unavailable: {exc}")
    yield cluster
    cluster.stop()


def submit(slurm: LocalSlurm, tmp: Path, config: Path, name: str, args: str = "") -> int:
    run_args = f"--set run.name={name} {args}".strip()
    env = {"CLUSTER": str(config), "PABAL_VENV": sys.prefix, "PABAL_ARGS": run_args}
    argv = ["--nodes=3", "--cpus-per-task=1", "--time=10", f"--output={tmp}/{name}-%j.out"]
    return slurm.submit([*argv, str(SBATCH)], env, cwd=REPO)


def output(tmp: Path, name: str, job: int) -> str:
    path = tmp / f"{name}-{job}.out"
    return path.read_text() if path.exists() else "(no job output)"


def run_dir(tmp: Path, name: str) -> Path:
    return tmp / "runs" / name


@pytest.mark.timeout(600)
def test_a_job_trains_to_its_budget_across_three_nodes(slurm: LocalSlurm, tmp_path: Path) -> None:
    job = submit(slurm, tmp_path, cluster_file(tmp_path), "slurm-a")
    state = slurm.wait_for(job, {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT"}, 300)
    assert state == "COMPLETED", output(tmp_path, "slurm-a", job)
    assert (checkpoint_version(run_dir(tmp_path, "slurm-a") / "checkpoints") or 0) >= 300
    nodes = slurm.command(["scontrol", "show", "job", str(job)]).stdout
    assert re.search(r"NodeList=n\[1-3\]", nodes), nodes


@pytest.mark.timeout(900)
def test_scancel_int_leaves_a_final_checkpoint_and_resume_continues(
    slurm: LocalSlurm, tmp_path: Path
) -> None:
    config = cluster_file(tmp_path)
    name = "slurm-b"
    job = submit(slurm, tmp_path, config, name, "--set budget.updates=1000000")
    log = run_dir(tmp_path, name) / "train.log"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and "eval at updates=" not in _read(log):
        time.sleep(1.0)
    assert "eval at updates=" in _read(log), output(tmp_path, name, job)
    slurm.command(["scancel", "--signal=INT", str(job)])
    state = slurm.wait_for(job, {"COMPLETED", "FAILED", "CANCELLED"}, 180)
    assert state in {"COMPLETED", "FAILED"}, state  # interrupted launchers exit 130
    final = checkpoint_version(run_dir(tmp_path, name) / "checkpoints")
    assert final is not None and final > 0, output(tmp_path, name, job)  # only a final one

    budget = final + 200
    again = submit(slurm, tmp_path, config, name, f"--resume --set budget.updates={budget}")
    state = slurm.wait_for(again, {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT"}, 300)
    assert state == "COMPLETED", output(tmp_path, name, again)
    owner_log = _read(run_dir(tmp_path, name) / "logs" / "owner-0.log")
    assert f"resumed from checkpoint at version {final}" in owner_log, owner_log[-2000:]
    assert (checkpoint_version(run_dir(tmp_path, name) / "checkpoints") or 0) >= budget


def _read(path: Path) -> str:
    return path.read_text() if path.exists() else ""
