"""Config: the paper's defaults, strict validation, overrides, and one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pabal.cli.launch import main
from pabal.config import (
    ConfigError,
    TrainConfig,
    batch_shares,
    dump_config,
    group_size,
    load_config,
    processes,
)

REPO = Path(__file__).resolve().parents[1]


def test_defaults_are_table_2():
    cfg = TrainConfig()
    a = cfg.algo
    assert (a.hidden_layers, a.hidden_units, a.activation) == (5, 256, "gelu")
    assert a.adam_betas == (0.9, 0.999)
    assert (a.actor_lr.start, a.actor_lr.end) == (5e-5, 5e-6)
    assert (a.critic_lr.start, a.critic_lr.end) == (1e-4, 1e-5)
    assert (a.alpha_lr.start, a.alpha_lr.end) == (5e-5, 5e-6)
    assert (a.gamma, a.tau, a.delay, a.reward_scale) == (0.99, 0.001, 2, 5.0)
    assert cfg.env.max_episode_steps == 1000
    t = cfg.topology
    assert (t.actors, t.buffers, t.learners) == (6, 4, 6)
    assert cfg.run.device == "auto"


@pytest.mark.parametrize("path", sorted((REPO / "configs").glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_validate(path):
    load_config(path)


def test_round_trip(tmp_path):
    cfg = load_config(REPO / "configs" / "single.yaml")
    saved = tmp_path / "c.yaml"
    saved.write_text(dump_config(cfg))
    assert load_config(saved) == cfg


def test_overrides_are_typed(tmp_path):
    cfg = load_config(None, ["algo.gamma=0.98", "algo.name=dsac-t", "run.progress=false"])
    assert cfg.algo.gamma == 0.98 and cfg.algo.name == "dsac-t" and cfg.run.progress is False
    cfg = load_config(None, ["algo.actor_lr={start: 1e-3, end: 1e-4}"])
    assert cfg.algo.actor_lr.end == 1e-4


BAD = [
    ("algo:\n  gama: 0.9\n", "algo.gama: unknown key"),
    ("algo:\n  gamma: high\n", "algo.gamma"),
    ("algo:\n  gamma: 1.5\n", "algo.gamma"),
    ("algo:\n  name: ppo\n", "algo.name"),
    ("topology:\n  actors: 0\n", "topology.actors"),
    ("eval:\n  episodes: 2\n  best_of: 3\n", "eval: best_of (3) exceeds episodes"),
    ("algo:\n  actor_lr: {start: 1e-5, end: 1e-4}\n", "algo.actor_lr"),
    ("run:\n  name: 'a b'\n", "run.name"),
    ("env: [1, 2]\n", "env"),
    ("- a\n- b\n", "expected a mapping"),
    ("algo: {gamma: 0.9\n", "invalid YAML"),
    ("cluster:\n  stall_timeout_s: 1\n", "cluster.stall_timeout_s"),
    ("cluster:\n  on_stall: reboot\n", "cluster.on_stall"),
]


@pytest.mark.parametrize(("text", "expected"), BAD)
def test_bad_config_names_the_key(tmp_path, text, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(str(path)) and expected in message
    assert "\n" not in message


def test_missing_file():
    with pytest.raises(ConfigError, match="file not found"):
        load_config("/nonexistent/pabal.yaml")


OVERRIDDEN = [
    ("{}\n", ["algo.gama=0.98"], "--set algo.gama=0.98: algo.gama: unknown key"),
    ("{}\n", ["algo.gamma=2"], "--set algo.gamma=2: algo.gamma"),
    ("{}\n", ["algo={gamma: 2}"], "--set algo={gamma: 2}: algo.gamma"),
    ("{}\n", ["eval.best_of=9"], "--set eval.best_of=9: eval: best_of (9) exceeds"),
    ("{}\n", ["algo.gamma=0.9", "algo.gamma=2"], "--set algo.gamma=2: algo.gamma"),
    ("{}\n", ["mode=cluster", "cluster.nodes=[{name: a, roles: [owner]}]"], "--set: "),
    ("algo: {gamma: 2}\n", ["algo.tau=0.1"], "{path}: algo.gamma"),
    ("mode: serial\n", ["algo.tau=0.1"], "{path}: mode"),
]


@pytest.mark.parametrize(("text", "overrides", "expected"), OVERRIDDEN)
def test_an_error_names_where_the_value_came_from(tmp_path, text, overrides, expected):
    """A key set with --set is blamed on --set, not on the file."""
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path, overrides)
    assert str(err.value).startswith(expected.replace("{path}", str(path))), str(err.value)
    assert (str(path) in str(err.value)) == expected.startswith("{path}")


@pytest.mark.parametrize("item", ["noequals", "=3", "run.name.x=1"])
def test_bad_override(item):
    with pytest.raises(ConfigError):
        load_config(None, [item])


def test_cli_bad_config_exits_2_with_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("algo:\n  hidden_units: -4\n")
    proc = subprocess.run(
        [sys.executable, "-m", "pabal.cli.launch", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "algo.hidden_units" in lines[0]
    assert "Traceback" not in proc.stderr


def test_cli_dry_run_prints_resolved_config(tmp_path, capsys):
    assert main([str(REPO / "configs" / "single.yaml"), "--dry-run", "--set", "algo.tau=0.01"]) == 0
    assert "tau: 0.01" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("learners", "per_version", "interval", "ok"),
    [(1, 1, 1, True), (1, 1, 2, False), (1, 4, 4, True), (2, 1, 2, True), (2, 1, 3, False)],
)
def test_learners_must_send_enough_gradients_per_broadcast(learners, per_version, interval, ok):
    sets = [
        "mode=cluster",
        "owner.combine=async",
        f"topology.learners={learners}",
        f"learner.gradients_per_version={per_version}",
        f"owner.publish_interval={interval}",
    ]
    if ok:
        load_config(None, sets)
    else:
        with pytest.raises(ConfigError, match=r"owner\.publish_interval .* exceeds"):
            load_config(None, sets)
    load_config(None, ["mode=single", *sets[1:]])  # one process: the learner never waits


@pytest.mark.parametrize(
    ("sets", "match"),
    [
        (["owner.publish_interval=2"], r"owner\.publish_interval \(2\) .* must be 1"),
        (["learner.gradients_per_version=3"], r"gradients_per_version \(3\) must be 1"),
        (
            ["algo.batch_size=2", "topology.learners=6", "owner.learners_per_round=3"],
            r"algo\.batch_size \(2\) is smaller than owner\.learners_per_round \(3\)",
        ),
        (["owner.max_staleness=4"], r"owner\.max_staleness is for owner\.combine async"),
    ],
)
def test_sync_combine_rejects_async_pacing_and_tiny_batches(sets, match):
    with pytest.raises(ConfigError, match=match):
        load_config(None, ["mode=cluster", "owner.combine=sync", *sets])
    load_config(None, ["mode=cluster", "owner.combine=async", *sets[:1]])


def test_learners_per_round_must_divide_the_learners():
    sets = ["mode=cluster", "topology.learners=6"]
    load_config(None, [*sets, "owner.learners_per_round=3"])
    with pytest.raises(ConfigError, match=r"not a multiple of owner\.learners_per_round \(4\)"):
        load_config(None, [*sets, "owner.learners_per_round=4"])


def test_rounds_in_flight_is_refused_under_async():
    with pytest.raises(ConfigError, match=r"owner\.rounds_in_flight is for owner\.combine sync"):
        load_config(None, ["mode=cluster", "owner.combine=async", "owner.rounds_in_flight=3"])
    load_config(None, ["mode=cluster", "owner.combine=async"])


@pytest.mark.parametrize(("batch", "learners"), [(256, 1), (256, 6), (7, 7), (10, 4)])
def test_batch_shares_sum_to_the_batch_and_differ_by_at_most_one(batch, learners):
    shares = batch_shares(batch, learners)
    assert sum(shares) == batch and len(shares) == learners
    assert max(shares) - min(shares) <= 1 and min(shares) >= 1


def test_a_config_resolved_before_the_combines_split_still_loads():
    """Saved run configs carry max_staleness: 32 under sync; --resume must read them."""
    cfg = load_config(None, ["mode=cluster", "owner.combine=sync", "owner.max_staleness=32"])
    assert cfg.owner.max_staleness is None and cfg.owner.rounds_in_flight == 2


@pytest.mark.parametrize(
    ("placed", "expected"),
    [
        (  # learner 0 joins the owner's process
            [("owner", 0), ("buffer", 0), ("learner", 0), ("learner", 1)],
            [[("owner", 0), ("learner", 0)], [("buffer", 0)], [("learner", 1)]],
        ),
        (  # another node's learner 0 runs alone, where it was placed
            [("buffer", 0), ("learner", 0), ("learner", 1)],
            [[("buffer", 0)], [("learner", 0)], [("learner", 1)]],
        ),
        ([("owner", 0), ("actor", 0)], [[("owner", 0)], [("actor", 0)]]),
    ],
)
def test_processes_host_learner_0_beside_the_owner_on_its_node(placed, expected):
    assert processes(placed) == expected


TWO_NODES = (
    "cluster.nodes=[{name: a, roles: [owner, evaluator, 'buffer:*', 'actor:*', 'learner:0']},"
    " {name: b, roles: ['learner:1']}]"
)


@pytest.mark.parametrize(
    ("sets", "match"),
    [
        ([TWO_NODES], r"learner:1 run elsewhere: place every learner on a"),
        (["algo.batch_size=1"], r"algo\.batch_size \(1\) is smaller than topology\.learners"),
        (["owner.publish_interval=2"], r"are for owner\.combine async"),
        (["owner.rounds_in_flight=3"], r"owner\.rounds_in_flight is for owner\.combine sync"),
    ],
)
def test_allreduce_keeps_the_learners_on_the_owners_node_and_refuses_other_keys(sets, match):
    base = ["mode=cluster", "owner.combine=allreduce", "topology.learners=2"]
    with pytest.raises(ConfigError, match=match):
        load_config(None, [*base, *sets])


@pytest.mark.parametrize(
    ("configured", "learners", "expected"), [(None, 6, 2), (4, 6, 4), (8, 3, 3)]
)
def test_the_group_takes_the_cores_or_owner_group_size(monkeypatch, configured, learners, expected):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    sets = ["mode=cluster", "owner.combine=allreduce", f"topology.learners={learners}"]
    if configured is not None:
        sets.append(f"owner.group_size={configured}")
    assert group_size(load_config(None, sets)) == expected
