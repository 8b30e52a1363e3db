"""`pabal curves`: runs grouped by variant, the mean over seeds with a 95% t-band, a PNG."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from scipy import stats

from pabal.cli.pabal import main
from pabal.config import dump_config, validate_config
from pabal.experiments.curves import band, build_curves

SCORES = {  # (variant, seed) -> eval/score at updates 100, 200
    (True, 0): [10.0, 30.0],
    (True, 1): [20.0, 50.0],
    (True, 2): [30.0, 40.0],
    (False, 0): [-5.0, 0.0],
    (False, 1): [-15.0],  # stopped early: one point
}


def make_run(root: Path, safe: bool, seed: int, **kwargs: float) -> Path:
    run = root / f"curve-{'safe' if safe else 'nosafe'}-{seed}{'-x' if kwargs else ''}"
    run.mkdir(parents=True)
    cfg = validate_config(
        {
            "run": {"name": run.name, "seed": seed},
            "env": {"id": "pabal/OnRampMerge-v0", "kwargs": {"safety_reward": safe, **kwargs}},
            "budget": {"updates": 200},
            "eval": {"interval_updates": 100},
        }
    )
    (run / "config.yaml").write_text(dump_config(cfg))
    with open(run / "metrics.csv", "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["time", "env_steps", "updates", "name", "value"])
        for i, score in enumerate(SCORES[safe, seed]):
            updates = 100 * (i + 1) + seed  # as a cluster's evaluator: past the interval point
            out.writerow([10.0 * (i + 1), 150 * (i + 1), updates, "eval/score", score])
            success = (score + 20.0) / 100.0  # 0.3, 0.5, ... for the success panel
            out.writerow([10.0 * (i + 1), 150 * (i + 1), updates, "eval/success_rate", success])
    (run / "events.jsonl").write_text(
        '{"time": 0, "event": "node_started", "node": "local", "processes": 5}\n'
        '{"time": 30, "event": "node_stopped", "node": "local"}\n'
    )
    return run


@pytest.fixture
def runs(tmp_path):
    return [make_run(tmp_path / "runs", safe, seed) for safe, seed in SCORES]


def test_mean_and_t_band_per_variant(runs):
    curves = {c.label: c for c in build_curves(runs) if c.metric == "eval/score"}
    safe = curves["DSAC with safety evaluation"]
    assert safe.updates == [100, 200] and safe.seeds_at == [3, 3]
    assert safe.mean == [20.0, 40.0]
    half = stats.t.ppf(0.975, 2) * 10.0 / 3**0.5  # sd of (10, 20, 30) is 10
    assert safe.low[0] == pytest.approx(20.0 - half) and safe.high[0] == pytest.approx(20.0 + half)
    nosafe = curves["DSAC without safety evaluation"]
    assert nosafe.seeds_at == [2, 1] and nosafe.mean == [-10.0, 0.0]
    assert nosafe.low[1] == nosafe.high[1] == 0.0  # one seed: no band
    assert safe.budget_updates == 200 and safe.wall_time_s == 30.0


def test_a_rates_band_stays_within_zero_and_one():
    mean, low, high = band([0.0, 0.9, 1.0], (0.0, 1.0))
    assert low == 0.0 and high == 1.0 and mean == pytest.approx(1.9 / 3)
    assert band([0.0, 0.9, 1.0])[1] < 0.0  # the plain t-interval leaves it


def test_runs_with_exploring_starts_are_a_group_of_their_own(runs, tmp_path):
    explored = make_run(tmp_path / "runs", True, 0, exploring_starts=0.25)
    labels = {c.label: c.runs for c in build_curves([*runs, explored])}
    assert labels["DSAC with safety evaluation, exploring starts 0.25"] == [str(explored)]
    assert len(labels["DSAC with safety evaluation"]) == 3


def test_success_rate_gets_its_own_curves(runs):
    success = {c.label: c for c in build_curves(runs) if c.metric == "eval/success_rate"}
    assert success["DSAC with safety evaluation"].mean == pytest.approx([0.4, 0.6])
    assert success["DSAC without safety evaluation"].seeds_at == [2, 1]


def test_cli_writes_png_and_json(runs, tmp_path, capsys):
    out = tmp_path / "curves.png"
    assert main(["curves", *map(str, runs), "--out", str(out), "--machine", "2 cores"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    data = json.loads(out.with_suffix(".json").read_text())
    assert "budget: 200 updates per run" in data["note"] and "on 2 cores" in data["note"]
    assert len(data["curves"]) == 4
    assert "score: 3 runs, last evaluation 40.00" in capsys.readouterr().out


def test_not_a_run_directory(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["curves", str(tmp_path / "empty")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_until_compares_runs_over_their_first_updates(runs):
    safe = next(
        c for c in build_curves(runs, until=150) if c.label == "DSAC with safety evaluation"
    )
    assert safe.updates == [100] and safe.mean == [20.0] and safe.budget_updates == 150


def test_until_must_be_positive(runs, capsys):
    assert main(["curves", *map(str, runs), "--until", "0"]) == 2
    assert "--until must be > 0" in capsys.readouterr().err
