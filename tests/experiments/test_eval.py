"""`pabal eval` on the real merge env: trials per method, the log that makes it resumable,
the report, and clear errors on bad input."""

from __future__ import annotations

import dataclasses
import json

import pytest

from pabal.cli.pabal import main
from pabal.experiments import evaluate
from pabal.experiments.evaluate import EvalError, TrialLog, make_settings, run_trials

from .helpers import tiny_policy_file

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def policies(tmp_path):
    return {
        "safe": tiny_policy_file(tmp_path / "safe.pt", seed=0),
        "nosafe": tiny_policy_file(tmp_path / "nosafe.pt", seed=1),
    }


def lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_trials_are_logged_and_an_evaluation_continues(tmp_path, policies):
    methods = ["sdsac-0.5", "dsac-safe", "gap-acceptance"]
    settings = make_settings(methods, "sparse", 7, policies)
    log = TrialLog(tmp_path / "out", settings)
    run_trials(settings, 2, 1, log)
    first = lines(tmp_path / "out" / "trials.jsonl")
    assert sorted((r["method"], r["seed"]) for r in first) == sorted(
        (m, s) for m in methods for s in (7, 8)
    )
    for r in first:
        assert r["outcome"] in {"success", "collision", "off_road", "accel_lane_end", "timeout"}
        assert 1 <= r["steps"] <= 300 and r["distance_m"] > 0
        if r["method"] != "sdsac-0.5":
            assert r["interventions"] == 0
    # The same command again runs nothing; with more trials it runs only the new scenes.
    again = TrialLog(tmp_path / "out", settings)
    run_trials(settings, 2, 1, again)
    assert len(lines(tmp_path / "out" / "trials.jsonl")) == 6
    run_trials(settings, 3, 1, again)
    seeds = [r["seed"] for r in lines(tmp_path / "out" / "trials.jsonl")]
    assert sorted(seeds) == [7] * 3 + [8] * 3 + [9] * 3


def test_the_same_scene_for_every_method(tmp_path, policies):
    """dsac-safe and dsac-nosafe on one policy file: identical trials, scene by scene."""
    same = {"safe": policies["safe"], "nosafe": policies["safe"]}
    settings = make_settings(["dsac-safe", "dsac-nosafe"], "medium", 0, same)
    log = TrialLog(tmp_path / "out", settings)
    run_trials(settings, 2, 1, log)
    by = {(r.method, r.seed): r for r in log.results}
    for seed in (0, 1):
        a, b = by["dsac-safe", seed].to_dict(), by["dsac-nosafe", seed].to_dict()
        a.pop("method"), b.pop("method")
        assert a == b


def test_another_evaluation_in_the_same_directory_is_refused(tmp_path, policies):
    TrialLog(tmp_path / "out", make_settings(["gap-acceptance"], "sparse", 0, policies))
    with pytest.raises(EvalError, match="density"):
        TrialLog(tmp_path / "out", make_settings(["gap-acceptance"], "dense", 0, policies))


def test_a_method_that_now_drives_differently_is_refused(tmp_path, policies, monkeypatch):
    settings = make_settings(["sdsac-0.5", "gap-acceptance"], "sparse", 0, policies)
    TrialLog(tmp_path / "out", settings)
    changed = dataclasses.replace(evaluate.BY_NAME["sdsac-0.5"], lookahead=(0.9,))
    monkeypatch.setitem(evaluate.BY_NAME, "sdsac-0.5", changed)
    with pytest.raises(EvalError, match=r"sdsac-0\.5 driven as .*'lookahead': \[0\.3\]"):
        TrialLog(tmp_path / "out", make_settings(["sdsac-0.5"], "sparse", 0, policies))
    # A method that did not change continues, and the other's definition is kept.
    TrialLog(tmp_path / "out", make_settings(["gap-acceptance"], "sparse", 0, policies))
    saved = json.loads((tmp_path / "out" / "settings.json").read_text())["definitions"]
    assert saved["sdsac-0.5"]["lookahead"] == [0.3]


def test_another_policy_file_is_refused(tmp_path, policies):
    TrialLog(tmp_path / "out", make_settings(["dsac-safe"], "sparse", 0, policies))
    other = {**policies, "safe": tiny_policy_file(tmp_path / "other.pt", seed=9)}
    with pytest.raises(EvalError, match="another safe policy"):
        TrialLog(tmp_path / "out", make_settings(["dsac-safe"], "sparse", 0, other))


def test_an_evaluation_without_definitions_is_refused(tmp_path, policies):
    TrialLog(tmp_path / "out", make_settings(["gap-acceptance"], "sparse", 0, policies))
    path = tmp_path / "out" / "settings.json"
    old = json.loads(path.read_text())
    del old["definitions"]
    path.write_text(json.dumps(old))
    with pytest.raises(EvalError, match="did not record how each method drives"):
        TrialLog(tmp_path / "out", make_settings(["gap-acceptance"], "sparse", 0, policies))


def test_cli_runs_workers_and_writes_the_report(tmp_path, policies, capsys):
    out = tmp_path / "eval"
    argv = ["eval", "--trials", "2", "--workers", "2", "--density", "sparse", "--out", str(out)]
    argv += ["--methods", "sdsac-0.1,dsac-nosafe,gap-acceptance"]
    argv += ["--policy-safe", str(policies["safe"]), "--policy-nosafe", str(policies["nosafe"])]
    assert main(argv) == 0
    table = (out / "table.md").read_text()
    assert "SDSAC, λ = 0.1" in table and "92.82 / 0.11 (3.1) / 7.07" in table
    report = json.loads((out / "results.json").read_text())
    assert [m["method"] for m in report["methods"]] == [
        "sdsac-0.1",
        "dsac-nosafe",
        "gap-acceptance",
    ]
    assert all(m["trials"] == 2 for m in report["methods"])
    assert report["settings"]["policy_sha256"].keys() == {"safe", "nosafe"}
    assert report["last_run"]["trials"] == 6 and report["last_run"]["workers"] == 2
    assert "table.md" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--methods", "dsac-fast"], "unknown method 'dsac-fast'"),
        (
            ["--methods", "sdsac-0.5", "--policy-safe", "missing.pt"],
            "missing.pt: policy file not found",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main(["eval", "--out", str(tmp_path / "e"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("argv", [["--trials", "0"], ["--density", "rush-hour"]])
def test_bad_arguments_are_argparse_errors(argv):
    with pytest.raises(SystemExit) as exc:
        main(["eval", *argv])
    assert exc.value.code == 2


def test_all_methods_by_default():
    assert evaluate.ALL_METHODS == [
        "sdsac-0.1", "sdsac-0.3", "sdsac-0.5", "sdsac-0.9", "sdsac-0.5-onestep", "dsac-safe",
        "dsac-nosafe", "gap-acceptance",
    ]  # fmt: skip


def test_a_half_written_last_trial_is_cut_off_and_runs_again(tmp_path, policies):
    settings = make_settings(["gap-acceptance"], "sparse", 0, policies)
    log = TrialLog(tmp_path / "out", settings)
    run_trials(settings, 2, 1, log)
    path = tmp_path / "out" / "trials.jsonl"
    whole = path.read_text()
    path.write_text(whole + whole.splitlines()[0][:40])  # kill -9 in the middle of a write
    again = TrialLog(tmp_path / "out", settings)
    assert len(again.results) == 2 and path.read_text() == whole
    run_trials(settings, 3, 1, again)
    assert [r["seed"] for r in lines(path)] == [0, 1, 2]


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("trials.jsonl", '{"method": "gap-acceptance"}\n', "trials.jsonl:1: not a trial record"),
        ("trials.jsonl", "garbage\n", "trials.jsonl:1: not a trial record"),
        ("settings.json", "{not json", "not an evaluation's settings"),
    ],
)
def test_a_damaged_output_directory_is_one_line_and_exit_2(
    tmp_path, policies, capsys, name, content, message
):
    out = tmp_path / "e"
    out.mkdir()
    (out / name).write_text(content)
    argv = ["eval", "--out", str(out), "--methods", "gap-acceptance"]
    assert main([*argv, "--policy-safe", str(policies["safe"])]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_the_plain_progress_line_gives_the_rate_and_the_time_left(monkeypatch, capsys):
    clock = [100.0]
    monkeypatch.setattr(evaluate.time, "monotonic", lambda: clock[0])
    progress = evaluate.EvalProgress(total=1000, done=100)  # 100 from an earlier invocation
    for _ in range(30):
        clock[0] += 1.5  # the line is due after 30 s: 20 trials, 1.5 s each, 880 left
        progress.advance()
    assert capsys.readouterr().err.strip() == "trials 120/1000, 0.7/s, 22m00s left"


@pytest.mark.parametrize(
    "limit", [{"steer_rate": 0.4}, {"steer_rate": 0.4, "steer_command": "rate"}]
)
def test_the_trials_run_in_the_env_the_policies_were_trained_for(tmp_path, limit):
    """Policies trained with a steering-rate limit (and turn commands) are evaluated under it,
    the rule too."""
    kwargs = {"density": "medium", "safety_reward": True, **limit}
    rate = {
        "safe": tiny_policy_file(tmp_path / "safe.pt", 0, kwargs),
        "nosafe": tiny_policy_file(tmp_path / "nosafe.pt", 1, {**kwargs, "safety_reward": False}),
    }
    settings = make_settings(["sdsac-0.5", "dsac-nosafe", "gap-acceptance"], "sparse", 3, rate)
    assert settings.env_kwargs == limit
    log = TrialLog(tmp_path / "out", settings)
    run_trials(settings, 1, 1, log)
    assert {r["method"] for r in lines(tmp_path / "out" / "trials.jsonl")} == {
        "sdsac-0.5",
        "dsac-nosafe",
        "gap-acceptance",
    }
    unlimited = make_settings(["sdsac-0.5"], "sparse", 3, {"safe": policies_without(tmp_path)})
    with pytest.raises(EvalError, match="another env_kwargs"):
        TrialLog(tmp_path / "out", unlimited)


def policies_without(tmp_path):
    return tiny_policy_file(tmp_path / "plain.pt", 2, {"density": "medium"})


def test_policies_trained_for_different_envs_are_refused(tmp_path):
    rate = {
        "safe": tiny_policy_file(tmp_path / "safe.pt", 0, {"steer_rate": 0.4}),
        "nosafe": tiny_policy_file(tmp_path / "nosafe.pt", 1, {}),
    }
    with pytest.raises(EvalError, match=r"trained with steer_rate=None, the safe policy with 0.4"):
        make_settings(["dsac-safe", "dsac-nosafe"], "sparse", 0, rate)
