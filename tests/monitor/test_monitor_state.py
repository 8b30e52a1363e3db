"""The monitor's snapshot model, with an injected clock: no Zenoh, no processes."""

from __future__ import annotations

import io
import json
import math

import pytest
from rich.console import Console

from pabal.config import ClusterConfig
from pabal.messages import EpisodeMessage, EvalMessage, Heartbeat
from pabal.metrics import outcome_rates
from pabal.monitor.state import (
    Limits,
    Link,
    Thresholds,
    Tracker,
    changes,
    classify,
    no_cluster_message,
    transport_losses,
    version_lag,
)
from pabal.monitor.view import WIDE, ascii_only, render, si, sparkline

T = Thresholds(late_s=2.5, dead_s=5.0)
EXPECTED = {("owner", 0): "n1", ("learner", 0): "n1", ("actor", 0): "n2"}


def beat(role="actor", index=0, uptime=10.0, pid=100, state="running", restarts=0, **counters):
    return Heartbeat(role, index, "host-a", pid, state, uptime, restarts, dict(counters))


def tracker(**kw) -> Tracker:
    return Tracker("run-1", started=0.0, expected=kw.pop("expected", EXPECTED), thresholds=T, **kw)


def view(snap, name):
    return next(p for p in snap.processes if p.name == name)


@pytest.mark.parametrize(
    ("age", "reported", "state"),
    [
        (0.0, "running", "alive"),
        (2.5, "running", "alive"),
        (2.6, "running", "late"),
        (5.0, "running", "late"),
        (5.1, "running", "dead"),
        (1.0, "stopping", "stopping"),
        (9.0, "stopping", "dead"),
        (9.0, "stopped", "stopped"),
        (9.0, "starting", "starting"),
        (119.0, "starting", "starting"),
        (121.0, "starting", "dead"),
    ],
)
def test_classify_by_heartbeat_age(age, reported, state):
    assert classify(age, reported, watched_s=60.0, t=T) == state


def test_never_seen_is_waiting_then_missing():
    assert classify(None, None, watched_s=1.0, t=T) == "waiting"
    assert classify(None, None, watched_s=3.0, t=T) == "missing"
    settled = Thresholds(2.5, 5.0, grace_s=1.0)  # --once --wait 1
    assert classify(None, None, watched_s=1.0, t=settled) == "missing"


def test_a_starting_beat_without_counters_is_shown_not_crashed_on():
    t = tracker()
    t.observe(beat("owner", uptime=0.1, state="starting"), at=0.0)
    t.observe(beat("learner", uptime=0.1, state="starting"), at=0.0)
    snap = t.snapshot(8.0)
    assert view(snap, "owner:0").state == "starting" and snap.totals.updates == 0
    assert view(snap, "learner:0").lag is None and snap.status == "unhealthy"
    t.observe(beat("owner", uptime=3.0, updates=0.0, weight_version=0.0), at=3.0)
    t.observe(beat("owner", uptime=4.0, updates=50.0, weight_version=50.0), at=4.0)
    assert view(t.snapshot(4.1), "owner:0").rate == pytest.approx(50.0)


def test_thresholds_follow_the_cluster_config():
    assert Thresholds.from_config(ClusterConfig()) == Thresholds(2.5, 5.0, 120.0)
    short = ClusterConfig(heartbeat_timeout_s=2.0, startup_timeout_s=30.0)
    assert Thresholds.from_config(short) == Thresholds(1.0, 2.0, 30.0)


def test_alive_late_dead_transitions_with_the_clock():
    t = tracker()
    for s in range(3):
        t.observe(beat(uptime=10.0 + s, env_steps=100.0 * s), at=float(s))
    assert view(t.snapshot(2.2), "actor:0").state == "alive"
    assert view(t.snapshot(5.0), "actor:0").state == "late"
    assert view(t.snapshot(7.5), "actor:0").state == "dead"
    snap = t.snapshot(7.5)
    assert view(snap, "owner:0").state == "missing"
    assert not snap.healthy and snap.status == "unhealthy"


def test_rates_use_the_process_uptime_not_arrival_jitter():
    t = tracker()
    for at, up, steps in ((0.0, 10.0, 0.0), (1.6, 11.0, 100.0), (1.9, 12.0, 200.0)):
        t.observe(beat(uptime=up, env_steps=steps, episodes=steps / 50), at=at)
    p = view(t.snapshot(2.0), "actor:0")
    assert p.rate == pytest.approx(100.0)
    assert p.rates["episodes"] == pytest.approx(2.0)


def test_rates_average_over_the_window_only():
    t = tracker()
    for s in range(12):  # 10 steps/s for 6 s, then 100/s
        steps = 10.0 * s if s <= 6 else 60.0 + 100.0 * (s - 6)
        t.observe(beat(uptime=float(s), env_steps=steps), at=float(s))
    assert view(t.snapshot(11.0), "actor:0").rate == pytest.approx(100.0)


def test_a_dead_process_has_no_rate_and_does_not_count_in_totals():
    t = tracker()
    t.observe(beat(uptime=1.0, env_steps=0.0), at=0.0)
    t.observe(beat(uptime=2.0, env_steps=50.0), at=1.0)
    snap = t.snapshot(10.0)
    assert view(snap, "actor:0").rate is None
    assert snap.totals.env_steps_rate is None
    assert snap.totals.env_steps == 50


def test_restart_resets_rates_and_keeps_env_steps_in_totals():
    t = tracker()
    t.observe(beat(pid=1, uptime=30.0, env_steps=900.0, episodes=9.0), at=0.0)
    t.observe(beat(pid=1, uptime=31.0, env_steps=1000.0, episodes=10.0), at=1.0)
    before = t.snapshot(1.0)
    assert view(before, "actor:0").rate == pytest.approx(100.0)
    t.observe(beat(pid=2, uptime=0.5, restarts=1, env_steps=10.0, episodes=0.0), at=5.0)
    snap = t.snapshot(5.1)
    p = view(snap, "actor:0")
    assert p.pid == 2 and p.restarts == 1 and p.rate is None
    assert snap.totals.env_steps == 1010 and snap.totals.restarts == 1
    assert snap.totals.episodes == 10
    assert any("restarted: pid 1 -> 2" in line for line in changes(before, snap))


def test_lag_is_extrapolated_to_the_followers_heartbeat():
    t = tracker()
    t.observe(beat("owner", uptime=10.0, updates=900.0, weight_version=900.0), at=0.0)
    t.observe(beat("owner", uptime=11.0, updates=1000.0, weight_version=1000.0), at=1.0)
    # Heard half a second after the owner's beat: the owner is then near 1050.
    t.observe(beat("learner", uptime=5.0, updates=10.0, weight_version=1040.0), at=1.5)
    t.observe(beat("actor", uptime=5.0, env_steps=10.0, weight_version=-1.0), at=1.5)
    snap = t.snapshot(1.6)
    assert view(snap, "learner:0").lag == 10
    assert view(snap, "actor:0").lag is None  # no weights yet
    assert "no weights yet" in view(snap, "actor:0").notes
    assert view(snap, "owner:0").lag is None


def test_a_spare_learner_is_shown_as_spare_not_as_waiting_for_weights():
    t = tracker()
    t.observe(
        beat("learner", index=3, uptime=5.0, updates=0.0, weight_version=-1.0, spare=1.0), at=0.0
    )
    notes = view(t.snapshot(0.1), "learner:3").notes
    assert notes == ("spare",)


def test_version_lag_never_negative_and_none_without_weights():
    assert version_lag(100, 0.0, None, 120, 0.0) == 0
    assert version_lag(100, 0.0, None, 90, 0.0) == 10
    assert version_lag(100, 0.0, 10.0, 90, 2.0) == 30
    assert version_lag(100, 0.0, 10.0, -1, 2.0) is None


def test_a_stale_learner_is_flagged():
    t = tracker(limits=Limits(max_staleness=8))
    t.observe(beat("owner", uptime=1.0, updates=500.0, weight_version=500.0), at=0.0)
    t.observe(beat("learner", uptime=1.0, updates=5.0, weight_version=400.0), at=0.0)
    assert "stale" in view(t.snapshot(0.5), "learner:0").notes


def test_losses_count_drops_rejections_and_real_gaps_only():
    counters = {
        "dropped/transitions": 3.0,
        "send_failed/gradients": 1.0,
        "gaps/transitions": 2.0,
        "gaps/policy": 500.0,  # superseded weights on a keep-last channel: not lost
        "gaps/weights": 40.0,
        "rejected/heartbeat": 4.0,
        "rejected": 1.0,
        "queue/transitions": 7.0,
    }
    assert transport_losses(counters) == (6, 5)


def test_queue_depths_and_buffer_fill():
    t = tracker(expected={})
    t.observe(
        beat(
            "buffer",
            buffer_fill=250.0,
            buffer_capacity=1000.0,
            inserted=250.0,
            sampled=0.0,
            **{"queue/transitions": 5.0, "queue/requests": 2.0},
        ),
        at=0.0,
    )
    p = view(t.snapshot(0.1), "buffer:0")
    assert p.buffer_fill == 0.25 and p.queue == 7 and p.expected


def test_a_process_the_config_does_not_name_is_marked_unexpected():
    t = tracker()
    t.observe(beat("actor", index=7, env_steps=1.0), at=0.0)
    assert not view(t.snapshot(0.1), "actor:7").expected


def test_outcome_rates():
    rates = outcome_rates(["success", "collision", "success", "off_road"])
    assert rates == {
        "success": 0.5,
        "collision": 0.25,
        "accel_lane_end": 0.0,
        "off_road": 0.25,
        "timeout": 0.0,
    }
    assert outcome_rates(["", ""]) == {}


def test_eval_and_episode_views():
    t = tracker()
    t.observe_eval(EvalMessage(100, (), -500.0), at=None)  # from metrics.csv
    t.observe_eval(EvalMessage(200, (-300.0, -100.0), -100.0, ("success", "collision")), 3.0)
    t.observe_episode(EpisodeMessage(0, 50, -250.0, 50, "timeout"))
    t.observe_episode(EpisodeMessage(0, 60, 900.0, 10, "success", exploring_start=True))
    snap = t.snapshot(4.0)
    assert snap.eval.scores == (-500.0, -100.0) and snap.eval.return_mean == -200.0
    assert snap.eval.outcomes["success"] == 0.5 and snap.eval.age_s == 1.0
    assert snap.episodes.return_mean == -250.0 and snap.episodes.outcomes["timeout"] == 1.0
    assert snap.episodes.count == 1  # an exploring start says nothing of the task


def test_nothing_seen_is_no_cluster_with_a_reason():
    t = tracker()
    down = t.snapshot(4.0, Link(("tcp/10.0.0.1:7447",), connected=False, error="timeout"))
    assert down.status == "no-cluster"
    assert "No Zenoh router reachable at tcp/10.0.0.1:7447" in no_cluster_message(down)
    wrong = t.snapshot(4.0, Link(("tcp/x:1",), connected=True, runs_heard=("other",)))
    assert "run(s) other" in no_cluster_message(wrong) and "--run" in no_cluster_message(wrong)
    early = t.snapshot(1.0, Link(("tcp/x:1",), connected=True))
    assert no_cluster_message(early).startswith("Waiting")


def test_snapshot_json_is_plain_json():
    t = tracker()
    t.observe(beat(uptime=1.0, env_steps=1.0, last_return=math.nan), at=0.0)
    data = json.loads(json.dumps(t.snapshot(1.0).to_dict(), allow_nan=False))
    actor = next(p for p in data["processes"] if p["name"] == "actor:0")
    assert actor["state"] == "alive" and actor["counters"]["last_return"] is None
    assert data["status"] == "unhealthy" and data["message"] is None


def test_changes_report_state_transitions():
    t = tracker()
    t.observe(beat(uptime=1.0, env_steps=1.0), at=0.0)
    a, b = t.snapshot(1.0), t.snapshot(6.0)
    assert "actor:0 alive -> dead" in changes(a, b)
    assert changes(None, a) == []


# ------------------------------------------------------------------------ rendering
def frame(snap, width: int) -> list[str]:
    console = Console(width=width, file=io.StringIO(), record=True, color_system=None)
    console.print(render(snap, width, Limits(max_staleness=8)))
    return console.export_text().splitlines()


def busy_tracker() -> Tracker:
    expected = {("owner", 0): "n"} | {
        (r, i): "n" for r in ("buffer", "learner", "actor") for i in range(6)
    }
    t = Tracker("cluster-20261212-120000", 0.0, expected, T)
    for s in range(3):
        t.observe(beat("owner", uptime=s, updates=1e6 + s, weight_version=1e6 + s), at=s)
        for i in range(6):
            t.observe(beat("actor", i, uptime=s, pid=10_000 + i, env_steps=1e7 + s), at=s)
            t.observe(beat("learner", i, uptime=s, updates=1e5, weight_version=999_990.0), at=s)
    t.observe_eval(EvalMessage(1, (-1.0,), -1.0, ("collision",)), 0.0)
    t.observe_eval(EvalMessage(2, (-0.5,), -0.5, ("success",)), 1.0)
    return t


@pytest.mark.parametrize("width", [80, 120, 200])
def test_frame_fits_the_terminal(width):
    lines = frame(busy_tracker().snapshot(2.5), width)
    assert max(len(line) for line in lines) <= width
    header = next(line for line in lines if line.startswith("PROCESS"))
    assert ("NOTES" in header) == (width >= WIDE)
    assert sum(line.startswith("buffer:") for line in lines) == 6  # never reported: missing
    assert any(line.startswith("buffer:0") and "missing" in line for line in lines)


def test_no_cluster_frame_is_a_message_not_an_empty_table():
    snap = tracker().snapshot(5.0, Link(("tcp/127.0.0.1:9",), connected=False))
    text = "\n".join(frame(snap, 80))
    assert "No Zenoh router reachable" in text and "PROCESS" not in text


def test_short_numbers_and_sparkline():
    assert [si(v) for v in (None, 0.5, 84.25, 999.6, 2712.0, 52_000.0, 1.5e6)] == [
        "-", "0.5", "84.2", "1000", "2.7k", "52k", "1.5M",
    ]  # fmt: skip
    assert sparkline([0, 1, 2, 3], 4) == "▁▃▆█"
    assert sparkline([5, 5], 4) == "▅▅"
    bars = sparkline(range(100), 10, ascii_only=True)
    assert len(bars) == 10 and bars.isascii() and bars[0] == "_" and bars[-1] == "@"


def test_an_ascii_console_gets_ascii_bars_and_cuts():
    raw = io.BytesIO()
    out = io.TextIOWrapper(raw, encoding="ascii")
    console = Console(width=60, file=out, color_system=None)
    assert ascii_only(console)
    console.print(render(busy_tracker().snapshot(2.5), 60, ascii_only=True))
    out.flush()
    text = raw.getvalue().decode("ascii")
    assert "trend " in text and "owner:0" in text


def test_work_that_stops_while_every_process_heartbeats_is_a_stall_in_red():
    """Actors step on, buffers take nothing: the line names what stopped and where."""
    expected = {(r, 0): "n" for r in ("owner", "buffer", "learner", "actor")}
    thresholds = Thresholds(2.5, 5.0, 120.0, stall_s=10.0)
    t = Tracker("run-1", 0.0, expected, thresholds, Limits(min_fill=50))
    for s in range(21):
        work = float(min(s, 4))  # everything but the actors' env steps stops at 4 s
        fill = {"buffer_fill": 100.0, "buffer_capacity": 1000.0}
        t.observe(beat("actor", uptime=s, env_steps=100.0 * s), at=s)
        t.observe(beat("buffer", uptime=s, inserted=work, **fill), at=s)
        t.observe(beat("learner", uptime=s, updates=work), at=s)
        t.observe(beat("owner", uptime=s, updates=work), at=s)
    assert t.snapshot(13.9).stall is None
    snap = t.snapshot(20.0)
    assert snap.stall is not None and snap.stall.where == "actors step, buffers receive nothing"
    assert not snap.healthy and snap.status == "unhealthy"
    stall = next(line for line in frame(snap, 200) if line.startswith("stalled"))
    assert stall == (
        "stalled: inserts, gradients, updates stopped advancing 16s ago while every process "
        "heartbeats; likely actors step, buffers receive nothing"
    )
    data = snap.to_dict()
    assert data["stall"]["stopped"] == ["inserts", "gradients", "updates"]
    assert data["stalled_s"] == 16.0
