"""The hour-of-faults soak (`pabal.testing.merge_soak`): its verdicts, and a short run of it.

The verdicts are pure functions of what the soak recorded and are tested on made-up records.
The short run soaks a tiny Pendulum training instead of the merge env, for the two faults the
other runtime tests do not inject (the router killed; a lost machine resumed from a corrupted
newest checkpoint); it needs root for the namespaces and skips without them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from pabal.config import load_config, placement
from pabal.testing import merge_soak as ms
from pabal.testing.configs import tiny_cluster


def beat(t: float, pid: int, updates: int) -> ms.Beat:
    return ms.Beat(t, "owner:0", pid, "running", {"updates": updates})


def test_the_soak_config_is_a_valid_cluster_over_three_nodes(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(ms.soak_config(ms.CONFIG, "10.9.9", 1000, 500)))
    cfg = load_config(path)
    plan = placement(cfg)
    assert cfg.mode == "cluster" and cfg.run.checkpoint_interval_updates == 500
    sizes = {node: len(procs) for node, procs in plan.items()}
    assert sizes == dict(zip(ms.NODES, (4, 1, 1), strict=True))
    assert cfg.cluster.connect == ["tcp/10.9.9.1:7447"]


def test_a_counter_that_falls_within_one_life_is_found_and_a_new_life_is_not() -> None:
    beats = [beat(0, 1, 10), beat(1, 1, 20), beat(2, 2, 12), beat(3, 2, 30)]
    assert ms.counter_went_back(beats) == []
    assert ms.counter_went_back([*beats, beat(4, 2, 29)]) == ["owner pid 2: updates 29 after 30"]


def test_rss_growth_counts_from_settling_over_the_longest_life() -> None:
    s = ms.SETTLE_S
    samples = [
        ms.RssSample(0, "faulted", "buffer:0", 7, 100.0),  # start-up: not counted
        ms.RssSample(s, "faulted", "buffer:0", 7, 300.0),
        ms.RssSample(s + 600, "faulted", "buffer:0", 7, 330.0),
        ms.RssSample(s + 700, "faulted", "buffer:0", 8, 50.0),  # a short new life
        ms.RssSample(2 * s + 700, "faulted", "buffer:0", 8, 500.0),
        ms.RssSample(2 * s + 710, "faulted", "buffer:0", 8, 900.0),
    ]
    assert ms.rss_growth(samples) == {("faulted", "buffer:0"): (300.0, 330.0, 30.0)}


@pytest.mark.parametrize(
    ("faulted", "problems"),
    [(0.9, 0), (0.8, 0), (0.79, 1)],
)
def test_the_faulted_success_must_lie_within_the_clean_runs_last_three(
    faulted: float, problems: int
) -> None:
    clean = {5000: 0.5, 10000: 0.8, 15000: 0.9, 20000: 0.85, 25000: 0.99}
    evals = {"faulted": {5000: 0.4, 20000: faulted}, "clean": clean}
    assert len(ms.success_problems(evals)) == problems


def test_no_shared_evaluation_is_a_problem() -> None:
    assert ms.success_problems({"faulted": {}, "clean": {5000: 1.0}})


@pytest.mark.zenoh
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_router_kill_and_a_corrupted_resume_recover(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    base = tiny_cluster("x", "tcp/127.0.0.1:1", 1_000_000, eval={"interval_updates": 500})
    base["buffer"].update(samples_per_insert=1, ratio_tolerance=3200, save_interval_s=5.0)
    del base["cluster"]
    config = tmp_path / "pendulum.yaml"
    config.write_text(yaml.safe_dump(base))
    argv = ["--config", str(config), "--kinds", "router,resume", "--minutes", "1.2"]
    argv += ["--min-gap", "15", "--max-gap", "18", "--grace", "0", "--checkpoint-every", "100"]
    code = ms.main([*argv, "--out", str(tmp_path / "soak")])
    if code == ms.EXIT_CANNOT_RUN:
        pytest.skip("network namespaces unavailable")
    report = json.loads((tmp_path / "soak" / "report.json").read_text())
    faults = {f["kind"]: f for f in report["faults"]}
    assert set(faults) == {"router", "resume"}, report["faults"]
    # Pendulum has no success rate, so the comparison must fail; the recovery times' goal is
    # the hour's, on an otherwise idle machine: here each fault need only recover.
    expected = {"no evaluation both runs reached"}
    assert set(report["problems"]) - expected == {
        p for p in report["problems"] if "s, goal" in p
    }, report["problems"]
    for fault in faults.values():
        assert fault["recovered_s"] is not None and fault["training_s"] is not None, fault
    # The newest checkpoint was corrupted: the run went back to the one before it.
    assert faults["resume"]["lost"] >= 100  # at least the interval of the corrupted one
    # and the buffer to the transitions it saved last, instead of an empty replay.
    log = tmp_path / "soak" / "faulted" / ms.NODES[0] / ms.RUN / "logs" / "buffer-0.log"
    assert "buffer 0: restored" in log.read_text()
