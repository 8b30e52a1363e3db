"""The recorder both modes share: what goes to metrics.csv, and when the budget is reached."""

from __future__ import annotations

from pabal import metrics
from pabal.messages import EpisodeMessage
from pabal.monitor.summary import read_rows
from pabal.rundir import RunDir
from pabal.runtime.recorder import Recorder
from pabal.transport.base import Channel
from pabal.transport.inproc import InProcTransport

OWNER = {
    "updates": 0.0,
    "stale_dropped": 2.0,
    "partial_rounds": 1.0,
    metrics.CRITIC_LOSS: 0.5,
    metrics.learning_rate("critic"): 3e-4,
    "dropped/weights": 4.0,  # a transport counter, as a process's first heartbeat carries
}


def recorder(tiny, **budget):
    cfg = tiny(run={"log_interval_updates": 10}, budget=budget or {"updates": 100})
    run_dir = RunDir(cfg.run.dir / cfg.run.name, resume=False)
    transport = InProcTransport()
    return Recorder(cfg, run_dir, transport), run_dir, transport


def test_the_owners_row_holds_the_learners_statistics_rates_and_the_buffers_fill(tiny):
    rec, run_dir, _ = recorder(tiny)
    rec.observe("owner", 0, OWNER)  # where the run starts
    rec.observe("buffer", 0, {"buffer_fill": 30.0})
    rec.observe("buffer", 1, {"buffer_fill": 12.0})
    rec.observe("owner", 0, {**OWNER, "updates": 9.0})  # no log point crossed yet
    rec.observe("owner", 0, {**OWNER, "updates": 11.0})
    run_dir.close()
    rows = {r.name: (r.updates, r.value) for r in read_rows(run_dir.root)}
    assert rows == {
        metrics.CRITIC_LOSS: (11, 0.5),
        metrics.learning_rate("critic"): (11, 3e-4),
        metrics.STALE_DROPPED: (11, 2.0),
        metrics.BUFFER_SIZE: (11, 42.0),
    }


def test_env_steps_add_up_over_actors_and_their_restarts(tiny):
    rec, run_dir, transport = recorder(tiny, env_steps=250, updates=10**6)
    rec.observe("actor", 0, {"env_steps": 100.0})
    rec.observe("actor", 1, {"env_steps": 90.0})
    rec.observe("actor", 1, {"env_steps": 5.0})  # actor 1 restarted
    assert rec.env_steps == 195 and not rec.budget_reached()
    rec.observe("actor", 0, {"env_steps": 155.0})
    assert rec.env_steps == 250 and rec.budget_reached()
    transport.publish(Channel.EPISODES, EpisodeMessage(0, 250, -3.0, 50))
    rec.poll()
    run_dir.close()
    assert rec.recent_returns == [-3.0]
    rows = [(r.env_steps, r.name) for r in read_rows(run_dir.root)]
    assert rows[:2] == [(250, metrics.EPISODE_RETURN), (250, metrics.EPISODE_LENGTH)]


def test_an_exploring_starts_return_is_kept_apart_from_the_tasks(tiny):
    rec, run_dir, transport = recorder(tiny)
    transport.publish(Channel.EPISODES, EpisodeMessage(0, 10, 900.0, 6, "success", True))
    transport.publish(Channel.EPISODES, EpisodeMessage(0, 60, -1000.0, 50, "accel_lane_end"))
    rec.poll()
    run_dir.close()
    assert rec.recent_returns == [-1000.0]
    rows = {r.name: r.value for r in read_rows(run_dir.root)}
    assert rows == {
        metrics.EXPLORING_RETURN: 900.0,
        metrics.EPISODE_RETURN: -1000.0,
        metrics.EPISODE_LENGTH: 50.0,
    }
