"""`pabal-monitor runs/<name>` on real and hand-made run directories; bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from pabal.cli.monitor import EXIT_OK, EXIT_USAGE, main
from pabal.monitor.summary import (
    Row,
    _restarts,
    read_rows,
    success_milestones,
    summarize,
    throughput,
    verdict,
)
from pabal.rundir import RunDir
from pabal.single import SingleProcessTrainer

PLOTS = ("eval_return.png", "losses.png", "alpha.png", "throughput.png")


def train(cfg) -> Path:
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    run_dir.save_config(cfg)
    trainer = SingleProcessTrainer(cfg, run_dir)
    try:
        trainer.run()
    finally:
        trainer.close()
    return cfg.run.dir / cfg.run.name


def metrics(root: Path) -> list[dict[str, str]]:
    with open(root / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_summary_of_a_single_process_run_matches_its_metrics(tiny, capsys):
    # delay 1: every logged update carries policy stats (alpha, entropy), which with the
    # default delay 2 land only on every other update.
    root = train(tiny(algo={"delay": 1}))
    assert main([str(root), "--json"]) == EXIT_OK
    data = json.loads(capsys.readouterr().out)
    rows = metrics(root)
    scores = [float(r["value"]) for r in rows if r["name"] == "eval/score"]
    returns = [float(r["value"]) for r in rows if r["name"] == "actor/episode_return"]
    ckpt = json.loads((root / "checkpoints" / "latest.json").read_text())[0]["updates"]
    assert data["status"] == "finished" and data["mode"] == "single"
    assert data["env_steps"] == 300 == data["budget_env_steps"]
    assert data["updates"] == ckpt == max(int(r["updates"]) for r in rows)
    assert data["evaluations"] == len(scores) >= 2
    assert data["final_eval"]["score"] == pytest.approx(scores[-1], rel=1e-5)
    assert data["best_eval"]["score"] == pytest.approx(max(scores), rel=1e-5)
    assert data["episodes"] == len(returns)
    assert data["recent_return"] == pytest.approx(sum(returns[-20:]) / len(returns[-20:]))
    assert data["restarts"] == {} and data["checkpoint"] == ckpt
    assert data["drops"]["owner/stale_dropped"] == 0
    assert data["wall_time_s"] is not None and data["env_steps_per_s"] > 0
    for name in PLOTS:
        png = root / "plots" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"plots/{name}" in data["plots"]
    assert not (root / "plots" / "success_rate.png").exists()  # Pendulum has no outcomes

    assert main([str(root), "--no-plots"]) == EXIT_OK
    text = capsys.readouterr().out
    assert "finished" in text and f"score {scores[-1]:.2f}" in text
    assert f"updates {ckpt:,}" in text and "env steps 300 (100%)" in text
    assert "time to quality" not in text  # nothing to reach without success rates


def write_run(root: Path, rows: list[tuple], events: list[tuple[str, dict]]) -> Path:
    root.mkdir(parents=True)
    with open(root / "metrics.csv", "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["time", "env_steps", "updates", "name", "value"])
        out.writerows(rows)
        f.write("12.5,40")  # the partial line a killed run leaves
    lines = [json.dumps({"time": 1000.0 + i, "event": k, **f}) for i, (k, f) in enumerate(events)]
    (root / "events.jsonl").write_text("\n".join(lines) + '\n{"time": 2000, "ev')  # killed
    return root


def test_cluster_log_restarts_outcomes_and_resumed_clock(tmp_path, capsys):
    rows = [
        (1.0, 100, 10, "eval/score", -50.0),
        (1.0, 100, 10, "eval/return_mean", -60.0),
        (1.0, 100, 10, "eval/success_rate", 0.2),
        (1.0, 100, 10, "eval/off_road_rate", 0.8),  # not in the final evaluation: not final
        (4.0, 400, 40, "learner/critic_loss", 1.5),
        (4.0, 400, 40, "dropped/gradients", 3.0),
        (4.0, 400, 40, "gaps/weights", 99.0),
        (0.5, 450, 45, "actor/episode_return", -70.0),  # resumed: the clock starts again
        (2.0, 600, 60, "eval/score", -20.0),
        (2.0, 600, 60, "eval/success_rate", 0.6),
    ]
    node = {"node": "local", "processes": 6}
    log = [
        ("node_started", node),
        ("hung", {"process": "actor:0", "silent_s": 5.2}),
        ("exited", {"process": "actor:0", "code": -9, "restart_in_s": 1.0}),
        ("restarted", {"process": "actor:0", "restarts": 1}),
        ("node_stopped", {"node": "local"}),
        ("node_started", node),
        ("exited", {"process": "evaluator:0", "code": 1, "restart_in_s": 1.0}),
        ("restarted", {"process": "evaluator:0", "restarts": 1}),
        ("budget_reached", {"updates": 60}),
        ("node_stopped", {"node": "local"}),
    ]
    root = write_run(tmp_path / "c", rows, log)
    s = summarize(root)
    assert s.status == "finished" and s.sessions == 2 and s.wall_time_s == 8.0
    assert s.restarts == {"actor:0": 1, "evaluator:0": 1}
    assert s.exits == {"actor:0": 1, "evaluator:0": 1} and s.hung == {"actor:0": 1}
    assert _restarts(s) == (
        "actor:0 exited 1x (1 hung), restarted 1x, evaluator:0 exited 1x, restarted 1x"
    )
    assert s.final_eval.score == -20.0 and s.best_eval.updates == 60
    assert s.final_outcomes == {"success": 0.6}
    assert s.drops == {"dropped/gradients": 3.0}  # superseded weights are not drops
    assert s.updates == 60 and s.env_steps == 600
    times = [r.time for r in read_rows(root)]
    assert times == sorted(times) and len(times) == len(rows)
    assert all(rate >= 0 for _, rate, _ in throughput(read_rows(root)))
    assert main([str(root)]) == EXIT_OK
    assert (root / "plots" / "success_rate.png").exists()
    assert "90% and 95% not reached" in capsys.readouterr().out


def test_unfinished_and_interrupted_runs(tmp_path):
    running = write_run(tmp_path / "a", [], [("node_started", {"node": "a", "processes": 6})])
    assert summarize(running).status.startswith("unfinished")
    stopped = write_run(
        tmp_path / "b",
        [],
        [
            ("start", {"updates": 0, "env_steps": 0}),
            ("interrupted", {}),
            ("stop", {"updates": 7, "env_steps": 80}),
        ],
    )  # fmt: skip
    s = summarize(stopped)
    assert s.status == "interrupted" and s.updates == 7 and s.env_steps == 80
    assert s.final_eval is None


def error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


def test_missing_config_is_one_line_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "nope.yaml"), "--once"]) == EXIT_USAGE
    assert "nope.yaml: no such file or directory" in error_line(capsys)


def test_bad_config_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("mode: cluster\ntopology: {actors: 0}\n")
    assert main([str(bad), "--once"]) == EXIT_USAGE
    assert "topology.actors" in error_line(capsys)
    bad.write_text("mode: cluster\nrun: [1, 2\n")
    assert main([str(bad), "--once"]) == EXIT_USAGE
    assert "invalid YAML" in error_line(capsys)


def test_a_path_that_is_neither_config_nor_run_dir(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(empty)]) == EXIT_USAGE
    assert "neither a config file nor a run directory" in error_line(capsys)
    picture = tmp_path / "notes.txt"
    picture.write_text("just some words\n")
    assert main([str(picture), "--once"]) == EXIT_USAGE
    assert "expected a mapping" in error_line(capsys)


def test_a_single_process_config_points_to_its_run_directory(tmp_path, capsys):
    single = tmp_path / "single.yaml"
    single.write_text(f"run: {{name: s, dir: {tmp_path / 'runs'}}}\n")
    assert main([str(single), "--once"]) == EXIT_USAGE
    assert f"pabal-monitor {tmp_path / 'runs' / 's'}" in error_line(capsys)


def test_nothing_to_watch_is_a_usage_error(capsys):
    assert main(["--once"]) == EXIT_USAGE
    assert "--connect and --run" in error_line(capsys)
    assert main(["--connect", "tcp/127.0.0.1:9", "--once"]) == EXIT_USAGE
    error_line(capsys)


def test_time_to_quality_is_the_first_evaluation_reaching_each_milestone():
    rows = [
        Row(60.0, 100, 5000, "eval/success_rate", 0.5),
        Row(120.0, 200, 10000, "eval/success_rate", 0.92),
        Row(180.0, 300, 15000, "eval/success_rate", 0.88),
        Row(240.0, 400, 20000, "eval/success_rate", 0.96),
        Row(250.0, 400, 20000, "eval/score", 0.99),  # another metric: not a success rate
    ]
    assert success_milestones(rows) == {
        "90%": {"updates": 10000, "time_s": 120.0},
        "95%": {"updates": 20000, "time_s": 240.0},
    }
    assert success_milestones(rows[:2]) == {"90%": {"updates": 10000, "time_s": 120.0}}


def success_rows(*rates: float) -> list[Row]:
    return [
        Row(60.0 * (i + 1), 1000 * (i + 1), 1000 * (i + 1), "eval/success_rate", r)
        for i, r in enumerate(rates)
    ]


@pytest.mark.parametrize(
    ("rates", "expected"),
    [
        (
            (0.5, 0.96, 0.9),
            "target 95% reached at updates 2,000 (2m00s); final 90% at updates 3,000",
        ),
        ((0.1, 0.5, 0.7), "not reached: best 70% at updates 3,000; last 3: 10%, 50%, 70% (rising)"),
        ((0.8, 0.82, 0.8), "last 3: 80%, 82%, 80% (flat)"),
        ((0.9, 0.7, 0.6, 0.5), "best 90% at updates 1,000; last 3: 70%, 60%, 50% (falling)"),
    ],
)
def test_the_verdict_against_the_target(rates, expected):
    assert expected in verdict(success_rows(*rates), 0.95)


def test_no_verdict_without_a_target_or_outcomes():
    assert verdict(success_rows(0.5), None) is None
    assert verdict([Row(1.0, 1, 1, "eval/score", 3.0)], 0.9) is None
