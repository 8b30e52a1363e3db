"""The run directory's event log: one JSON line and one train.log line per event."""

from __future__ import annotations

import json

import pytest

from pabal.rundir import EVENT_LINES, Event, RunDir


def test_an_event_is_one_json_line_and_one_log_line(tmp_path):
    run = RunDir(tmp_path / "r", resume=False)
    run.event("eval", updates=10, best_of=3, episodes=5, score=-1.234)
    run.event("budget_reached", updates=10)
    run.close()
    entries = [json.loads(x) for x in (tmp_path / "r" / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in entries] == ["eval", "budget_reached"]
    assert entries[0]["score"] == -1.234 and entries[0]["time"] > 0
    log = (tmp_path / "r" / "train.log").read_text().splitlines()
    assert log[0].endswith(" eval at updates=10: best 3 of 5 = -1.23")
    events = RunDir.read_events(tmp_path / "r")
    assert events[1] == Event("budget_reached", {"updates": 10}, entries[1]["time"])


@pytest.mark.parametrize(("kind", "fields"), [("no_such_event", {}), ("eval", {"updates": 1})])
def test_unknown_events_and_missing_fields_are_refused_before_anything_is_written(
    tmp_path, kind, fields
):
    run = RunDir(tmp_path / "r", resume=False)
    with pytest.raises(KeyError):
        run.event(kind, **fields)
    run.close()
    assert (tmp_path / "r" / "events.jsonl").read_text() == ""


def test_reading_skips_broken_lines_and_unknown_kinds(tmp_path):
    (tmp_path / "events.jsonl").write_text(
        '{"time": 1, "event": "interrupted"}\n[1]\n{"time": 2, "event": "later_kind"}\n'
        '{"time": 3, "event": "restarted", "restarts": 1}\n'  # no process
        '{"time": 4, "event": "stop", "updates": "many", "env_steps": 1}\n'
        '{"time": 5, "event": "eval", "updates": 1, "best_of": 1, "episodes": 1, "score": "x"}\n'
        '{"ti'
    )
    assert RunDir.read_events(tmp_path) == [Event("interrupted", {}, 1.0)]
    assert set(EVENT_LINES) >= {"start", "stop", "node_started", "node_stopped", "eval"}
