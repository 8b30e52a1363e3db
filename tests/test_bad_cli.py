"""Bad cluster and training files, and bad command lines: one clear line, exit code 2."""

from __future__ import annotations

import pytest

from pabal.cli.launch import main

GOOD_CLUSTER = """
mode: cluster
topology: {actors: 2, buffers: 1, learners: 1}
cluster:
  nodes:
    - {name: a, roles: [owner, evaluator, "buffer:*", "learner:*"]}
    - {name: b, roles: ["actor:*"]}
"""

BAD_FILES = {
    "unknown top-level key": ("algorithm: {name: dsac}\n", "algorithm: unknown key"),
    "unknown nested key": ("buffer: {size: 10}\n", "buffer.size: unknown key"),
    "wrong type": ("budget: {updates: many}\n", "budget.updates"),
    "negative": ("algo: {batch_size: -1}\n", "algo.batch_size"),
    "zero tau": ("algo: {tau: 0}\n", "algo.tau"),
    "gamma above one": ("algo: {gamma: 1.01}\n", "algo.gamma"),
    "bad activation": ("algo: {activation: sigmoid}\n", "algo.activation"),
    "bad precision": ("algo: {precision: fp8}\n", "algo.precision"),
    "bad device": ("run: {device: tpu}\n", "run.device"),
    "bad mode": ("mode: serial\n", "mode"),
    "lr rising": ("algo: {critic_lr: {start: 1.0e-5, end: 1.0e-3}}\n", "algo.critic_lr"),
    "lr not a mapping": ("algo: {critic_lr: 0.001}\n", "algo.critic_lr"),
    "best_of > episodes": ("eval: {episodes: 3, best_of: 5}\n", "best_of (5) exceeds episodes"),
    "zero actors": ("topology: {actors: 0}\n", "topology.actors"),
    "list at top": ("[1, 2]\n", "expected a mapping"),
    "invalid yaml": ("algo: {gamma: [0.9\n", "invalid YAML"),
    "tab indentation": ("algo:\n\tgamma: 0.9\n", "invalid YAML"),
    "bad role": (
        "mode: cluster\ncluster: {nodes: [{name: a, roles: [owner, mentor]}]}\n",
        "role 'mentor'",
    ),
    "role index out of range": (
        "mode: cluster\ntopology: {actors: 2}\ncluster: {nodes: [{name: a, roles: "
        '[owner, evaluator, "buffer:*", "learner:*", "actor:0-5"]}]}\n',
        "'actor:0-5' is outside actor 0-1",
    ),
    "process placed twice": (
        "mode: cluster\ntopology: {actors: 1, buffers: 1, learners: 1}\ncluster: {nodes: ["
        '{name: a, roles: [owner, evaluator, "buffer:*", "learner:*", "actor:*"]},'
        '{name: b, roles: ["actor:0"]}]}\n',
        "actor:0 placed on both a and b",
    ),
    "process not placed": (
        'mode: cluster\ncluster: {nodes: [{name: a, roles: [owner, "actor:*"]}]}\n',
        "no node runs",
    ),
    "duplicate node names": (
        "mode: cluster\ntopology: {actors: 1, buffers: 1, learners: 1}\ncluster: {nodes: ["
        '{name: a, roles: [owner, evaluator, "buffer:*", "learner:*"]},'
        '{name: a, roles: ["actor:*"]}]}\n',
        "duplicate node names",
    ),
    "router on unknown node": ("mode: cluster\ncluster: {router_node: z}\n", "cluster.router_node"),
    "malformed endpoint": (
        "mode: cluster\ncluster: {listen: ['localhost:7447']}\n",
        "cluster.listen",
    ),
    "bad port": ("mode: cluster\ncluster: {connect: ['tcp/1.2.3.4:abc']}\n", "cluster.connect"),
    "empty file": ("", "empty config; write {} in it"),
    "only comments": ("# nothing set yet\n", "empty config"),
    "bad node name": ("mode: cluster\ncluster: {nodes: [{name: 'a b', roles: [owner]}]}\n", "name"),
}


@pytest.mark.parametrize(("text", "expected"), BAD_FILES.values(), ids=BAD_FILES.keys())
def test_bad_file(tmp_path, capsys, text, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main([str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and expected in err[0], err


def run_cli(tmp_path, capsys, text: str, *args: str) -> tuple[int, list[str]]:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    code = main([str(path), *args])
    return code, capsys.readouterr().err.strip().splitlines()


def test_node_that_does_not_exist(tmp_path, capsys):
    code, err = run_cli(tmp_path, capsys, GOOD_CLUSTER, "--node", "c")
    assert code == 2 and len(err) == 1 and "'c' is not a node" in err[0]


def test_multi_node_needs_node(tmp_path, capsys):
    code, err = run_cli(tmp_path, capsys, GOOD_CLUSTER)
    assert code == 2 and len(err) == 1 and "name one" in err[0]


def test_node_in_single_mode(tmp_path, capsys):
    code, err = run_cli(tmp_path, capsys, "mode: single\n", "--node", "local")
    assert code == 2 and "only for mode: cluster" in err[0]


def test_unbindable_listen_endpoint(tmp_path, capsys):
    text = (
        f"mode: cluster\nrun: {{dir: {tmp_path}}}\ncluster: {{listen: ['tcp/203.0.113.7:7447']}}\n"
    )
    code, err = run_cli(tmp_path, capsys, text)
    assert code == 2 and len(err) == 1 and "cannot listen on tcp/203.0.113.7:7447" in err[0]


def test_bad_override_value(tmp_path, capsys):
    code, err = run_cli(tmp_path, capsys, "{}\n", "--set", "algo.gamma=[", "--dry-run")
    assert code == 2 and "not valid YAML" in err[0]


def test_unknown_env_id(tmp_path, capsys):
    text = f"run: {{dir: {tmp_path}, progress: false}}\nenv: {{id: NoSuchEnv-v9}}\n"
    code, err = run_cli(tmp_path, capsys, text)
    assert code == 2 and len(err) == 1 and "env.id" in err[0]


def test_env_with_discrete_actions(tmp_path, capsys):
    text = f"run: {{dir: {tmp_path}, progress: false}}\nenv: {{id: CartPole-v1}}\n"
    code, err = run_cli(tmp_path, capsys, text)
    assert code == 2 and "flat Box action space" in err[0]


def test_resume_without_a_run(tmp_path, capsys):
    code, err = run_cli(tmp_path, capsys, f"run: {{dir: {tmp_path}}}\n", "--resume")
    assert code == 2 and "nothing to resume" in err[0]


@pytest.mark.parametrize("spec", ["learner", "mentor:0", "learner:x"])
def test_worker_refuses_a_bad_hosted_role(spec, capsys):
    from pabal.runtime import worker

    with pytest.raises(SystemExit) as exc:
        worker.main(["--config", "c.yaml", "--role", "owner", "--also", spec])
    assert exc.value.code == 2 and "expected ROLE:INDEX" in capsys.readouterr().err
