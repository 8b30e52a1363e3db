"""Bad cluster and training files, bad command lines, and every input file of every entry
point in every bad form: one clear line, exit code 2."""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import tiny_config

from pabal.cli import monitor, pabal
from pabal.cli.launch import main
from pabal.config import dump_config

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


def test_a_bad_set_is_blamed_on_set_not_on_the_file(tmp_path, capsys):
    code, err = run_cli(tmp_path, capsys, "{}\n", "--set", "algo.gama=0.98", "--dry-run")
    assert code == 2 and err == [
        "pabal-launch: error: --set algo.gama=0.98: algo.gama: unknown key"
    ]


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


# ---------------------------------------------------------------- every input file, every form
def _directory(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path.unlink(missing_ok=True)
    path.mkdir()


def _unreadable(path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """chmod 000. Root reads such a file all the same (and the suite may run as root), so for
    root opening it is made to fail as it does for anyone else, with EACCES."""
    if not path.exists():
        path.write_bytes(b"{}\n")
    path.chmod(0)
    if os.geteuid() != 0:
        return
    real = io.open

    def guarded(file, *args, **kwargs):
        if isinstance(file, str | os.PathLike) and Path(file) == path:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real(file, *args, **kwargs)

    monkeypatch.setattr(io, "open", guarded)
    monkeypatch.setattr(builtins, "open", guarded)


Form = Callable[[Path, pytest.MonkeyPatch], None]
FORMS: dict[str, Form] = {
    "not UTF-8": lambda path, _: path.write_bytes(b"run: {name: caf\xe9}\n\xff\xfe\n"),
    "empty": lambda path, _: path.write_bytes(b""),
    "a directory": _directory,
    "unreadable": _unreadable,
}
ALL = tuple(FORMS)
# An empty log is what a run killed at its start leaves; events.jsonl takes damaged lines too.
LOG = ("not UTF-8", "a directory", "unreadable")
EVENTS = ("a directory", "unreadable")

MAINS = {"pabal-launch": main, "pabal-monitor": monitor.main, "pabal": pabal.main}


def _run_dir(tmp_path: Path) -> Path:
    """A run directory as a stopped run leaves it: config, metrics, events, no checkpoint."""
    cfg = tiny_config(tmp_path / "runs")
    root = cfg.run.dir / cfg.run.name
    (root / "checkpoints").mkdir(parents=True)
    (root / "config.yaml").write_text(dump_config(cfg))
    (root / "metrics.csv").write_text("time,env_steps,updates,name,value\n1.0,10,0,x,1\n")
    (root / "events.jsonl").write_text(
        '{"time": 1, "event": "start", "updates": 0, "env_steps": 0}\n'
    )
    (tmp_path / "c.yaml").write_text(dump_config(cfg))
    return root


def _eval_dir(tmp_path: Path) -> Path:
    """A `pabal eval` directory with one gap-acceptance trial."""
    from pabal.experiments.evaluate import BY_NAME, method_definition

    out = tmp_path / "e"
    out.mkdir()
    trial = {"method": "gap-acceptance", "seed": 0, "outcome": "success", "steps": 50}
    trial |= dict.fromkeys(("sim_time", "distance_m", "mean_speed", "mean_abs_jerk"), 1.0)
    trial |= {"mean_abs_yaw_rate": 0.1, "interventions": 0, "infeasible": 0}
    (out / "trials.jsonl").write_text(json.dumps(trial) + "\n")
    definition = method_definition(BY_NAME["gap-acceptance"])
    settings = {"density": "medium", "seed": 0, "definitions": {"gap-acceptance": definition}}
    (out / "settings.json").write_text(json.dumps(settings | {"policies": {}, "policy_sha256": {}}))
    return out


Setup = Callable[[Path], tuple[list[str], Path]]


def _in_run(file: str, command: Callable[[Path, Path], list[str]]) -> Setup:
    def setup(tmp_path: Path) -> tuple[list[str], Path]:
        root = _run_dir(tmp_path)
        return command(root, tmp_path), root / file

    return setup


def _in_eval(file: str, command: Callable[[Path, Path], list[str]]) -> Setup:
    def setup(tmp_path: Path) -> tuple[list[str], Path]:
        out = _eval_dir(tmp_path)
        return command(out, tmp_path), out / file

    return setup


def _given(command: Callable[[Path, Path], list[str]], name: str) -> Setup:
    return lambda tmp_path: (command(tmp_path / name, tmp_path), tmp_path / name)


def _eval_policy(policy: Path, tmp: Path) -> list[str]:
    args = ["--methods", "dsac-safe", "--policy-safe", str(policy), "--out", str(tmp / "e")]
    return ["pabal", "eval", *args]


def _demo(policy: Path, tmp: Path) -> list[str]:
    return ["pabal", "demo", "--policy", str(policy), "--density", "sparse", "--out", str(tmp)]


def _eval_trials(out: Path, _tmp: Path) -> list[str]:
    return ["pabal", "eval", "--methods", "gap-acceptance", "--trials", "1", "--out", str(out)]


def _replay(out: Path, tmp: Path) -> list[str]:
    args = ["--method", "gap-acceptance", "--trial", "0", "--out", str(tmp / "r")]
    return ["pabal", "replay", str(out), *args]


# entry point (the file it reads) -> its command line and that file, given a directory to use
ENTRY_POINTS: dict[str, tuple[Setup, tuple[str, ...]]] = {
    "pabal-launch CONFIG": (_given(lambda c, _: ["pabal-launch", str(c)], "c.yaml"), ALL),
    "pabal-launch --resume (config.yaml)": (
        _in_run("config.yaml", lambda _, t: ["pabal-launch", str(t / "c.yaml"), "--resume"]),
        ALL,
    ),
    "pabal-monitor CONFIG": (
        _given(lambda c, _: ["pabal-monitor", str(c), "--once"], "c.yaml"),
        ALL,
    ),
    **{
        f"pabal-monitor RUN ({file})": (
            _in_run(file, lambda r, _: ["pabal-monitor", str(r), "--no-plots"]),
            forms,
        )
        for file, forms in (("config.yaml", ALL), ("metrics.csv", LOG), ("events.jsonl", EVENTS))
    },
    **{
        f"pabal curves RUN ({file})": (
            _in_run(file, lambda r, t: ["pabal", "curves", str(r), "--out", str(t / "c.png")]),
            forms,
        )
        for file, forms in (("config.yaml", ALL), ("metrics.csv", LOG))
    },
    **{
        f"pabal export RUN ({file})": (
            _in_run(file, lambda r, t: ["pabal", "export", str(r), str(t / "p.pt")]),
            forms,
        )
        for file, forms in (("config.yaml", ALL), ("metrics.csv", LOG), ("events.jsonl", EVENTS))
    },
    "pabal eval --policy-safe": (_given(_eval_policy, "p.pt"), ALL),
    "pabal eval --out (settings.json)": (_in_eval("settings.json", _eval_trials), ALL),
    "pabal eval --out (trials.jsonl)": (_in_eval("trials.jsonl", _eval_trials), LOG),
    "pabal demo --policy": (_given(_demo, "p.pt"), ALL),
    "pabal replay EVAL_DIR (trials.jsonl)": (_in_eval("trials.jsonl", _replay), ALL),
    "pabal replay EVAL_DIR (settings.json)": (_in_eval("settings.json", _replay), ALL),
}
CASES = [(entry, form) for entry, (_, forms) in ENTRY_POINTS.items() for form in forms]


@pytest.mark.parametrize(("entry", "form"), CASES, ids=[f"{e}: {f}" for e, f in CASES])
def test_a_bad_input_file_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, entry, form):
    setup, _ = ENTRY_POINTS[entry]
    argv, bad = setup(tmp_path)
    FORMS[form](bad, monkeypatch)
    code = MAINS[argv[0]](argv[1:])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert "Traceback" not in out + err
    assert code == 2 and len(lines) == 1 and str(bad) in lines[0], (code, err)
