"""The files in deploy/ stay true: valid cluster files, real flags, real nodes, a real router.

Every `pabal-launch` command line in deploy/ (unit, batch script, the README's code, the
example files' comments) is parsed with pabal-launch's own parser; where it names one of the
examples, its --node must be a node of that example and its --set overrides must apply.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shlex
import shutil
import socket
import stat
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from pabal.cli.launch import main as launch_main
from pabal.cli.launch import parse_args
from pabal.config import TrainConfig, load_config, placement

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
EXAMPLES = sorted(DEPLOY.glob("*.yaml"))
SHELL_OPERATORS = {"&&", "||", ";", "|", "&", ">", ">>", "2>&1"}
PLACEHOLDER = "<placeholder>"
# Values for the scripts' variables, so that what they build must load: PABAL_ARGS holds flags
# (one real flag stands in), the others parts of endpoints.
VARIABLES = {"PABAL_ARGS": "--resume", "PABAL_PORT": "7447", "LEADER_HOST": "node-0.cluster"}


@dataclass(frozen=True)
class Command:
    source: str
    line: str
    args: list[str]


def _relative(path: Path) -> str:
    return str(path.relative_to(REPO))


def _substitute(text: str, variables: dict[str, str]) -> str:
    """Shell and systemd placeholders -> known values, or a marker no real value contains."""

    def value(match: re.Match[str]) -> str:
        name = match.group(1) or match.group(2)
        return variables.get(name, VARIABLES.get(name, PLACEHOLDER))

    text = re.sub(r"\$\{([^}]*)\}|\$([A-Za-z_][A-Za-z0-9_]*)", value, text)
    return re.sub(r"%[a-zA-Z]", PLACEHOLDER, text)  # systemd specifiers such as %i


def _invocations(tokens: list[str]) -> list[list[str]]:
    """pabal-launch's arguments in a tokenized shell line, also inside `ssh host '...'`."""
    found = []
    for i, token in enumerate(tokens):
        if os.path.basename(token) == "pabal-launch":
            args = []
            for arg in tokens[i + 1 :]:
                if arg in SHELL_OPERATORS:
                    break
                args.append(arg)
            found.append(args)
        elif "pabal-launch" in token and " " in token:
            found += _invocations(shlex.split(token, comments=True))
    return found


def _logical_lines(text: str) -> list[str]:
    return text.replace("\\\n", " ").splitlines()


def _shell_lines(path: Path) -> list[str]:
    """Lines of a script, unit or YAML file; a comment's text counts (usage examples)."""
    lines = []
    for line in _logical_lines(path.read_text()):
        stripped = line.strip()
        lines.append(stripped[1:] if stripped.startswith("#") else stripped)
    return lines


def _markdown_lines(path: Path) -> list[str]:
    """Fenced code blocks and inline code spans of a Markdown file."""
    text = path.read_text()
    blocks = re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.M | re.S)
    lines = [line for block in blocks for line in _logical_lines(block)]
    prose = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    return lines + re.findall(r"`([^`\n]+)`", prose)


def _sbatch_default(name: str) -> str:
    text = (DEPLOY / "slurm.sbatch").read_text()
    match = re.search(rf"^{name}=\$\{{{name}:-\"?([^\"}}]+)\"?\}}", text, flags=re.M)
    assert match, f"slurm.sbatch sets no default for {name}"
    return match.group(1)


def commands() -> list[Command]:
    sources = [
        *((p, _shell_lines(p)) for p in sorted(DEPLOY.glob("*.service"))),
        *((p, _shell_lines(p)) for p in sorted(DEPLOY.glob("*.sbatch"))),
        *((p, _shell_lines(p)) for p in EXAMPLES),
        (DEPLOY / "README.md", _markdown_lines(DEPLOY / "README.md")),
    ]
    variables = {"CLUSTER": _sbatch_default("CLUSTER")}
    found = []
    for path, lines in sources:
        for line in lines:
            if "pabal-launch" not in line:
                continue
            tokens = shlex.split(_substitute(line, variables), comments=True)
            for args in _invocations(tokens):
                if args:  # a bare `pabal-launch` in prose names the program, not a command
                    found.append(Command(_relative(path), line, args))
    return found


COMMANDS = commands()


def _real_flags() -> set[str]:
    """pabal-launch's long options, from its own --help (argparse would accept prefixes too)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        parse_args(["--help"])
    return set(re.findall(r"(--[a-z][a-z-]*)", out.getvalue()))


def _is_placeholder(value: str) -> bool:
    """A substituted variable, or prose's stand-ins such as NAME or <node>."""
    return PLACEHOLDER in value or re.fullmatch(r"[A-Z_]+|<[^>]+>", value) is not None


def _example(config: Path) -> Path | None:
    path = config if config.is_absolute() else REPO / config
    return path.resolve() if path.resolve() in EXAMPLES else None


def _nodes(cfg: TrainConfig) -> list[str]:
    return [n.name for n in cfg.cluster.nodes]


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_is_a_valid_cluster_file(path: Path) -> None:
    cfg = load_config(path)
    assert cfg.mode == "cluster"
    plan = placement(cfg)
    assert set(plan) == set(_nodes(cfg)) and all(plan.values())
    assert cfg.cluster.leader in _nodes(cfg)
    assert all(ep.startswith(("tcp/", "tls/")) for ep in cfg.cluster.listen + cfg.cluster.endpoints)


def test_examples_are_the_documented_layouts() -> None:
    local = load_config(DEPLOY / "local.yaml")
    assert (local.topology.actors, local.topology.buffers, local.topology.learners) == (6, 4, 6)
    assert local.cluster.listen == ["tcp/127.0.0.1:7447"] and len(local.cluster.nodes) == 1
    three = load_config(DEPLOY / "three-machines.yaml")
    plan = placement(three)
    assert len(plan) == 3 and three.cluster.leader == "learner-host"
    assert {r for r, _ in plan["learner-host"]} == {"owner", "evaluator", "buffer", "learner"}
    assert [len(procs) for node, procs in plan.items() if node != "learner-host"] == [3, 3]
    assert three.cluster.listen == ["tcp/0.0.0.0:7447"] and three.cluster.connect


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_dry_run_prints_every_node(path: Path, capsys: pytest.CaptureFixture) -> None:
    cfg = load_config(path)
    assert launch_main([str(path), "--dry-run", "--node", cfg.cluster.leader]) == 0
    out = capsys.readouterr().out
    for node in _nodes(cfg):
        assert f"node {node}:" in out


def test_every_deploy_file_shows_a_command() -> None:
    sources = {c.source for c in COMMANDS}
    expected = {"deploy/pabal-node@.service", "deploy/slurm.sbatch", "deploy/README.md"}
    assert expected <= sources, sources
    assert sum(c.source == "deploy/README.md" for c in COMMANDS) >= 10


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: f"{c.source}:{' '.join(c.args)}")
def test_command_uses_real_flags_and_nodes(command: Command) -> None:
    flags = {a.split("=", 1)[0] for a in command.args if a.startswith("--")}
    assert flags <= _real_flags(), f"{command.source}: not a flag of pabal-launch: {command.line}"
    try:
        args = parse_args(command.args)
    except SystemExit:
        pytest.fail(f"{command.source}: pabal-launch rejects: {command.line}")
    example = _example(args.config)
    if example is None:
        return
    cfg = load_config(example, args.overrides)  # every --set names a real key
    if args.node is not None and not _is_placeholder(args.node):
        assert args.node in _nodes(cfg), f"{command.source}: {command.line}"
    if len(cfg.cluster.nodes) > 1 and not args.dry_run:
        assert args.node is not None, f"{command.source}: multi-node run without --node"


def test_systemd_unit() -> None:
    unit = (DEPLOY / "pabal-node@.service").read_text()
    settings = dict(
        line.split("=", 1) for line in unit.splitlines() if re.match(r"^[A-Z]\w*=", line)
    )
    assert settings["KillSignal"] == "SIGINT" and settings["KillMode"] == "mixed"
    assert "--node %i" in settings["ExecStart"]
    assert settings["Restart"] == "on-failure" and settings["RestartPreventExitStatus"] == "2"
    assert "130" in settings["SuccessExitStatus"].split()
    # The launcher's own shutdown (cluster.shutdown_timeout_s) must end before systemd kills.
    shutdown = max(load_config(p).cluster.shutdown_timeout_s for p in EXAMPLES)
    assert float(settings["TimeoutStopSec"]) > shutdown


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze")
def test_systemd_unit_verifies(tmp_path: Path) -> None:
    unit = (DEPLOY / "pabal-node@.service").read_text()
    launcher = Path(sys.executable).parent / "pabal-launch"
    assert launcher.exists(), launcher
    (tmp_path / "pabal-node@.service").write_text(
        unit.replace("/opt/pabal/.venv/bin/pabal-launch", str(launcher))
    )
    instance = tmp_path / "pabal-node@learner-host.service"
    instance.symlink_to(tmp_path / "pabal-node@.service")
    result = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(instance)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0 and not result.stderr.strip(), result.stderr


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


def test_slurm_script_starts_one_launcher_per_node(tmp_path: Path) -> None:
    """Run the batch script under stand-ins for srun, scontrol and pabal-launch."""
    bin_dir, venv_bin, calls = tmp_path / "bin", tmp_path / "venv" / "bin", tmp_path / "calls"
    for d in (bin_dir, venv_bin, calls):
        d.mkdir(parents=True)
    _executable(bin_dir / "scontrol", "#!/usr/bin/env bash\nprintf 'gpu-07\\ngpu-08\\ngpu-09\\n'\n")
    # srun: drop its options, run the task once per node with that node's SLURM_NODEID.
    _executable(
        bin_dir / "srun",
        "#!/usr/bin/env bash\nwhile [[ $1 == --* ]]; do shift; done\n"
        'for ((i = 0; i < SLURM_JOB_NUM_NODES; i++)); do SLURM_NODEID=$i "$@" || exit; done\n',
    )
    _executable(
        venv_bin / "pabal-launch",
        f"#!{sys.executable}\nimport json, os, sys\n"
        f"open(os.path.join({str(calls)!r}, os.environ['SLURM_NODEID']), 'w')"
        ".write(json.dumps(sys.argv[1:]))\n",
    )
    env = {
        "PATH": f"{bin_dir}:{os.environ['PATH']}",
        "SLURM_JOB_NUM_NODES": "3",
        "SLURM_JOB_NODELIST": "gpu-[07-09]",
        "SLURM_SUBMIT_DIR": str(REPO),
        "PABAL_VENV": str(tmp_path / "venv"),
        "PABAL_ARGS": "--resume",
    }
    result = subprocess.run(
        ["bash", str(DEPLOY / "slurm.sbatch")], env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    sbatch_nodes = re.search(
        r"^#SBATCH --nodes=(\d+)$", (DEPLOY / "slurm.sbatch").read_text(), re.M
    )
    assert sbatch_nodes and int(sbatch_nodes.group(1)) == 3
    cluster = REPO / _sbatch_default("CLUSTER")
    names = _sbatch_default("PABAL_NODES").split()
    assert names == _nodes(load_config(cluster)) and names[0] == load_config(cluster).cluster.leader
    for node_id, name in enumerate(names):
        args = parse_args(json.loads((calls / str(node_id)).read_text()))
        assert (args.node, args.resume, REPO / args.config) == (name, True, cluster)
        cfg = load_config(cluster, args.overrides)
        assert cfg.cluster.endpoints == ["tcp/gpu-07:7447"]
        assert cfg.cluster.listen == ["tcp/0.0.0.0:7447"]


def test_slurm_script_refuses_a_node_count_mismatch(tmp_path: Path) -> None:
    env = {**os.environ, "SLURM_JOB_NUM_NODES": "2", "SLURM_JOB_NODELIST": "gpu-[07-08]"}
    result = subprocess.run(
        ["bash", str(DEPLOY / "slurm.sbatch")],
        env=env,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert result.returncode == 2 and "PABAL_NODES names 3 nodes" in result.stderr


def _router_config():
    import zenoh

    return zenoh.Config.from_json5((DEPLOY / "zenoh-router.json5").read_text())


def _resolved(settings: dict) -> dict:
    """A Zenoh config with every default filled in, as plain data."""
    import zenoh

    return json.loads(str(zenoh.Config.from_json5(json.dumps(settings))))


def test_router_config_is_what_the_launcher_starts() -> None:
    from pabal.config import ClusterConfig
    from pabal.runtime.router import router_settings
    from pabal.transport.zenoh_transport import session_config

    conf = _router_config()
    listen = json.loads(conf.get_json("listen/endpoints"))
    assert listen == ["tcp/0.0.0.0:7447"]
    # The whole resolved config, every default included, equals the leader's router's.
    leaders = router_settings(ClusterConfig(listen=listen))
    assert json.loads(str(conf)) == _resolved(leaders)
    assert _resolved(leaders) == json.loads(str(session_config("router", listen=listen)))


def test_the_printed_router_config_carries_tls_and_per_role_access_control(tmp_path, capsys):
    """`--print-config` is the config the leader's router runs with: with per-role
    certificates, mutual TLS and a deny-by-default access control derived from the channels."""
    from pabal.config import dump_config, validate_config
    from pabal.runtime.router import main as router_main
    from pabal.transport.acl import access_control

    tls = {
        "ca": "/etc/pabal/ca.pem",
        "cert": "/etc/pabal/{role}.pem",
        "key": "/etc/pabal/{role}.key",
    }
    cfg = validate_config(
        {"mode": "cluster", "cluster": {"listen": ["tls/0.0.0.0:7447"], "tls": tls}}
    )
    path = tmp_path / "cluster.yaml"
    path.write_text(dump_config(cfg))
    assert router_main(["--config", str(path), "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    resolved = _resolved(printed)
    assert resolved["access_control"]["enabled"] is True
    assert resolved["access_control"]["default_permission"] == "deny"
    assert printed["access_control"] == access_control()
    link = resolved["transport"]["link"]["tls"]
    assert link["enable_mtls"] is True and link["listen_certificate"] == "/etc/pabal/router.pem"
    assert resolved["listen"]["endpoints"] == ["tls/0.0.0.0:7447"]


@pytest.mark.zenoh
def test_router_config_routes_messages() -> None:
    import zenoh

    from pabal.transport.zenoh_transport import session_config

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    conf = _router_config()
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    router = zenoh.open(conf)
    a = zenoh.open(session_config("client", connect=[endpoint]))
    b = zenoh.open(session_config("client", connect=[endpoint]))
    got: list[bytes] = []
    sub = b.declare_subscriber("pabal/deploy-test/x", lambda s: got.append(s.payload.to_bytes()))
    try:
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            a.put("pabal/deploy-test/x", b"through zenohd's config")
            time.sleep(0.1)
        assert got and got[0] == b"through zenohd's config"
    finally:
        sub.undeclare()
        for session in (a, b, router):
            session.close()
