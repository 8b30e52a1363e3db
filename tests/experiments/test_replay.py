"""`pabal replay`: a trial of a `pabal eval` run driven again, as an animation, ending as it
was recorded."""

from __future__ import annotations

import json

import pytest
from PIL import Image

from pabal.cli.pabal import main
from pabal.experiments.evaluate import TrialLog, make_settings, run_trials

from .helpers import tiny_policy_file

pytestmark = [pytest.mark.sumo, pytest.mark.timeout(240)]
METHODS = ["sdsac-0.5", "dsac-safe", "gap-acceptance"]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    policy = tiny_policy_file(root / "safe.pt", seed=0)
    settings = make_settings(METHODS, "sparse", 3, {"safe": policy, "nosafe": policy})
    run_trials(settings, 2, 1, TrialLog(root / "eval", settings))
    return root


@pytest.mark.parametrize("method", METHODS)
def test_each_method_replays_as_recorded(evaluated, method, capsys):
    out = evaluated / "replay"
    assert (
        main(
            [
                "replay",
                str(evaluated / "eval"),
                "--method",
                method,
                "--trial",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out.strip()
    assert printed.startswith(f"{method} trial 1 (seed 4): ") and "as recorded" in printed
    trial = next(
        t
        for t in map(json.loads, (evaluated / "eval" / "trials.jsonl").read_text().splitlines())
        if t["method"] == method and t["seed"] == 4
    )
    assert trial["outcome"] in printed
    with Image.open(out / f"{method}-1.gif") as gif:
        assert gif.n_frames == trial["steps"]


def edited_copy(evaluated, tmp_path, edit) -> str:
    """A copy of the evaluation whose settings.json `edit` changed."""
    copy = tmp_path / "eval"
    copy.mkdir()
    for name in ("trials.jsonl", "settings.json"):
        (copy / name).write_text((evaluated / "eval" / name).read_text())
    settings = json.loads((copy / "settings.json").read_text())
    edit(settings)
    (copy / "settings.json").write_text(json.dumps(settings))
    return str(copy)


def test_a_changed_policy_is_refused(evaluated, tmp_path, capsys):
    other = str(tiny_policy_file(tmp_path / "other.pt", seed=5))
    copy = edited_copy(evaluated, tmp_path, lambda s: s["policies"].update(safe=other))
    assert main(["replay", copy, "--method", "sdsac-0.5", "--trial", "0"]) == 2
    assert "changed since the evaluation" in capsys.readouterr().err


def test_a_method_evaluated_with_another_definition_is_refused(evaluated, tmp_path, capsys):
    copy = edited_copy(
        evaluated, tmp_path, lambda s: s["definitions"]["sdsac-0.5"].update(lookahead=[])
    )
    assert main(["replay", copy, "--method", "sdsac-0.5", "--trial", "0"]) == 2
    assert "cannot be replayed" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("method", "trial", "message"),
    [("dsac-fast", 0, "unknown method"), ("gap-acceptance", 2, "has 2 trials")],
)
def test_bad_input_is_one_line_and_exit_2(evaluated, method, trial, message, capsys):
    argv = ["replay", str(evaluated / "eval"), "--method", method, "--trial", str(trial)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err
