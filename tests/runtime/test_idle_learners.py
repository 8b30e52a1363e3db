"""A run whose learners would not all compute says so in one line (and in events.jsonl), so
that adding learners never slows a run without a word."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pabal.config import load_config
from pabal.rundir import RunDir
from pabal.runtime.launcher import Launcher

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("sets", "kind", "computing"),
    [
        ([], "spares", 2),  # the default: 2 rounds in flight x 1 learner per round
        (["owner.learners_per_round=3"], None, 6),
        (["owner.combine=allreduce", "owner.group_size=2"], "standby", 2),
        (["owner.combine=allreduce", "owner.group_size=6"], None, 6),
        (["owner.combine=async"], None, 6),
    ],
)
def test_idle_learners_are_named(tmp_path, capsys, sets, kind, computing) -> None:
    cfg = load_config(REPO / "configs" / "cluster.yaml", [f"run.dir={tmp_path}", *sets])
    run_dir = RunDir(tmp_path / cfg.run.name, resume=False)
    Launcher(cfg, "local", run_dir, tmp_path / "config.yaml")._say_who_stands_by()
    run_dir.close()
    out = capsys.readouterr().out
    events = [json.loads(line) for line in (run_dir.root / "events.jsonl").read_text().splitlines()]
    noted = [e for e in events if e["event"] in ("spares", "standby")]
    if kind is None:
        assert not noted and not out
    else:
        assert [e["event"] for e in noted] == [kind]
        assert noted[0]["computing"] == computing and noted[0]["learners"] == 6
        assert out.startswith(f"pabal-launch: {computing} of 6 learners compute"), out
