"""The README and the pages it leads to stay true: every config field is in the configuration
reference, every command they show runs its program's real parser on real inputs, every path
they name exists, and the README's code runs."""

from __future__ import annotations

import argparse
import fnmatch
import importlib
import importlib.util
import os
import re
import runpy
import shlex
import sys
import tomllib
import typing
from collections.abc import Callable
from pathlib import Path

import pytest
from pydantic import BaseModel

from pabal.bundled import find_config
from pabal.config import TrainConfig, load_config

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
CONFIGURATION = (REPO / "docs" / "configuration.md").read_text()
# The pages whose commands and paths are checked: the README, the latest results with their
# commands, running in full and the configuration reference (paths relative to the repository,
# links to each page's directory).
PAGES = {
    name: (REPO / name).read_text()
    for name in ("README.md", "docs/results.md", "docs/running.md", "docs/configuration.md")
}
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
SCRIPTS = PYPROJECT["project"]["scripts"]  # program -> "module:function"
IGNORED = [line.strip().strip("/") for line in (REPO / ".gitignore").read_text().splitlines()]
# What the repository holds at its top: a path a page names starts with one of these.
TOP = {
    p.name
    for p in REPO.iterdir()
    if not p.name.startswith(".") and not any(fnmatch.fnmatch(p.name, i) for i in IGNORED)
}
SHELL_OPERATORS = {"&&", "||", ";", "|", "&"}


def models(annotation: object) -> list[type[BaseModel]]:
    """The models a field holds: itself, or inside a list or an optional."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in models(arg)]


def fields(model: type[BaseModel], prefix: str = "") -> list[str]:
    out = []
    for name, info in model.model_fields.items():
        out.append(prefix + name)
        for sub in models(info.annotation):
            out += fields(sub, prefix + name + ".")
    return out


@pytest.mark.parametrize("path", fields(TrainConfig))
def test_every_config_field_is_in_the_reference(path):
    """A row of docs/configuration.md names it (tests/test_config_reference.py checks that the
    file is what the models render, each field with its description)."""
    key = re.escape(path.split(".")[-1])
    assert re.search(rf"^\| \[?`{key}`", CONFIGURATION, re.M), f"no row for {path}"


def test_the_readme_leads_to_the_reference_and_the_results():
    for page in ("docs/configuration.md", "docs/results.md", "docs/running.md"):
        assert f"]({page})" in README, page


def test_quick_start_commands_are_make_targets():
    makefile = (REPO / "Makefile").read_text()
    for target in re.findall(r"^make (\w+)", README, re.M):
        assert re.search(rf"^{target}:", makefile, re.M), target
    assert "make test" in (REPO / ".ci" / "run").read_text()


# ------------------------------------------------------------------ the pages' code
def blocks(language: str = "", pages: tuple[str, ...] = tuple(PAGES)) -> list[str]:
    return [
        b
        for page in pages
        for lang, b in re.findall(r"^```(\w*)\n(.*?)^```", PAGES[page], re.M | re.S)
        if lang == language
    ]


def spans() -> list[str]:
    """Inline code of the prose, a span that breaks across lines joined again."""
    found = []
    for text in PAGES.values():
        prose = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
        found += [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", prose)]
    return found


def links() -> list[str]:
    """The targets of the pages' links and images, as paths from the repository's top."""
    found = []
    for page, text in PAGES.items():
        for target in re.findall(r"\]\(([^)]+)\)", text):
            target = target.split("#")[0]
            if target and "://" not in target:
                found.append(os.path.normpath(os.path.join(os.path.dirname(page), target)))
    return found


def command_lines() -> list[str]:
    lines = [line.split(" #")[0].strip() for block in blocks() for line in block.splitlines()]
    return [line for line in lines + spans() if line]


def commands() -> list[list[str]]:
    """Every command: a line or span cut at shell operators, without `VAR=value` and sudo,
    that names a program; a bare program name (with its subcommand) names it, runs nothing."""
    found = []
    for line in command_lines():
        try:
            tokens = shlex.split(line)
        except ValueError:  # prose in backticks, e.g. an unbalanced quote
            continue
        segment: list[str] = []
        for token in [*tokens, "&&"]:
            if token not in SHELL_OPERATORS:
                segment.append(token)
                continue
            while segment and (re.fullmatch(r"[A-Z_]+=\S*", segment[0]) or segment[0] == "sudo"):
                segment.pop(0)
            program = segment[0] if segment and not segment[0].endswith("/") else ""
            if Path(program).name in PROGRAMS and not _bare(segment):
                found.append(segment)
            segment = []
    return found


def _bare(command: list[str]) -> bool:
    name = Path(command[0]).name
    return (len(command) == 1 and name in SCRIPTS) or (name == "pabal" and len(command) == 2)


def _placeholder(value: str | Path) -> bool:
    """NAME, CONFIG or <name> stand for something the reader picks."""
    return any(re.fullmatch(r"[A-Z_]+(\.\w+)?|.*<[^>]+>.*", part) for part in Path(value).parts)


class Parsed(Exception):
    """What a program's parser made of its command line: it would run from here."""


def parse(monkeypatch: pytest.MonkeyPatch, run: Callable[[], object], argv: list[str]):
    """The namespace `run`'s argparse parser makes of `argv`; the program stops there."""
    real = argparse.ArgumentParser.parse_args

    def stop(self, args=None, namespace=None):
        raise Parsed(real(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", stop)
    monkeypatch.setattr(sys, "argv", argv)
    try:
        run()
    except Parsed as done:
        return done.args[0]
    except SystemExit as exc:
        pytest.fail(f"{' '.join(argv)}: its parser refuses it (exit {exc.code})")
    pytest.fail(f"{' '.join(argv)}: ran without parsing a command line")


def _entry(program: str) -> Callable[[list[str]], object]:
    module, function = SCRIPTS[program].split(":")
    return getattr(importlib.import_module(module), function)


def check_launch(args: argparse.Namespace) -> None:
    if _placeholder(args.config):
        return
    path = REPO / args.config
    if not path.exists():  # a bundled config's name
        path = find_config(args.config)
    cfg = load_config(path, args.overrides)  # every --set names a real key
    if args.node is not None and not _placeholder(args.node):
        assert args.node in [n.name for n in cfg.cluster.nodes]


def check_monitor(args: argparse.Namespace) -> None:
    if args.target is None or _placeholder(args.target):
        return
    target = Path(args.target)
    if target.parts[0] == "runs":  # the run directory of a config the pages launch
        names = {load_config(c).run.name for c in (REPO / "configs").glob("*.yaml")}
        assert target.name in names, f"pabal-monitor {target}: no config runs {target.name}"
    else:
        load_config(REPO / target)


def check_pabal(args: argparse.Namespace, produced: set[Path]) -> None:
    """Every input a subcommand reads is in the repository, a placeholder, or what another
    command of the pages writes (`pabal eval`'s directory)."""
    inputs = {
        "curves": lambda: args.runs,
        "export": lambda: [args.run_dir],
        "replay": lambda: [args.eval_dir],
        "eval": lambda: [args.policy_safe, args.policy_nosafe],
        "demo": lambda: [args.policy],
    }[args.command]()
    for path in inputs:
        if not _placeholder(path) and path not in produced:
            assert (REPO / path).exists(), f"pabal {args.command}: {path} is not in the repository"


def check_python(command: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """`python -m MODULE ARGS` or `python SCRIPT ARGS`: the module's main or the script parses
    ARGS (a standard module, e.g. venv, exists); one needing the bench extras is skipped
    without them."""
    if command[1] == "-m":
        module = command[2]
        assert importlib.util.find_spec(module) is not None, module
        if not module.startswith("pabal"):
            return
        run, argv = (lambda: importlib.import_module(module).main()), command[2:]
    else:
        script = REPO / command[1]
        assert script.is_file(), command[1]
        run, argv = (lambda: runpy.run_path(str(script), run_name="__main__")), command[1:]
    try:
        parse(monkeypatch, run, argv)
    except ModuleNotFoundError as exc:
        extras = " ".join(PYPROJECT["project"]["optional-dependencies"]["bench"])
        if exc.name is None or exc.name.replace("_", "-") not in extras:
            raise
        pytest.skip(f"{command[1]} needs the bench extras ({exc.name})")


def check_pip(command: list[str]) -> None:
    """`pip install ...`: an extra that pyproject.toml defines, or a version of a dependency
    that pyproject.toml admits."""
    from packaging.requirements import Requirement

    extras = PYPROJECT["project"]["optional-dependencies"]
    wanted = {Requirement(r).name: Requirement(r) for r in PYPROJECT["project"]["dependencies"]}
    wheel = f"dist/pabal-{PYPROJECT['project']['version']}-py3-none-any.whl"
    for arg in command[2:]:
        if arg.endswith(".whl"):
            assert arg == wheel, f"{arg}: python -m build writes {wheel}"
        elif arg.startswith(".["):
            assert set(arg[2:-1].split(",")) <= set(extras), arg
        elif not arg.startswith("-"):
            pinned = Requirement(arg)
            version = next(iter(pinned.specifier)).version
            assert wanted[pinned.name].specifier.contains(version), arg


def check_make(command: list[str]) -> None:
    makefile = (REPO / "Makefile").read_text()
    for target in (a for a in command[1:] if not a.startswith("-")):
        assert re.search(rf"^{re.escape(target)}:", makefile, re.M), target


def check_pytest(command: list[str]) -> None:
    for path in (a for a in command[1:] if not a.startswith("-")):
        assert (REPO / path).exists(), path


def check_tensorboard(command: list[str]) -> None:
    assert any(
        r.startswith("tensorboard") for r in PYPROJECT["project"]["optional-dependencies"]["dev"]
    )


PROGRAMS = {*SCRIPTS, "python", "python3", "make", "pip", "pytest", "tensorboard"}
COMMANDS = commands()


def test_the_pages_show_each_kind_of_command():
    names = {Path(c[0]).name for c in COMMANDS}
    assert names >= {*SCRIPTS, "python", "make", "pip", "pytest", "tensorboard"}, names
    assert len(COMMANDS) >= 40


@pytest.mark.parametrize("command", COMMANDS, ids=[" ".join(c) for c in COMMANDS])
def test_command_parses_and_its_inputs_exist(command, monkeypatch):
    name = Path(command[0]).name
    if name in SCRIPTS:
        args = parse(monkeypatch, lambda: _entry(name)(command[1:]), command)
        if name == "pabal-launch":
            check_launch(args)
        elif name == "pabal-monitor":
            check_monitor(args)
        else:
            evaluation = parse(monkeypatch, lambda: _entry(name)(["eval"]), ["pabal", "eval"])
            check_pabal(args, produced={evaluation.out})
    elif name.startswith("python"):
        check_python(command, monkeypatch)
    else:
        {"pip": check_pip, "make": check_make, "pytest": check_pytest}.get(name, check_tensorboard)(
            command
        )


def named_paths() -> list[str]:
    """Paths in the repository that the pages name: in links, code and layout trees."""
    words = [w for text in [*blocks(), *spans()] for w in text.split()]
    words += links() + layout_paths()
    paths = {w.strip("(),;:.'\"") for w in words}
    return sorted(p for p in paths if p.split("/")[0] in TOP and ("/" in p or "." in p))


def layout_paths() -> list[str]:
    """Files a tree of the pages names: an entry indented by two spaces is inside the
    directory above it, and a bare file name in an entry's description is in its directory."""
    found = []
    for block in blocks():
        top = here = ""
        for line in block.splitlines():
            words = line.split()
            if not words:
                continue
            if line[:1].strip():  # a top entry
                top = here = words[0] if words[0].endswith("/") else ""
                found.append(words.pop(0))
            elif re.match(r"  \S", line) and top:  # an entry inside it
                entry = top + words.pop(0)
                here = entry if entry.endswith("/") else top
                found.append(entry)
            names = (w.strip("(),;:`") for w in words)
            found += [here + n for n in names if re.fullmatch(r"[\w-]+\.(py|yaml|md|sh|toml)", n)]
    return found


ENV_IDS = ("pabal/OnRampMerge-v0",)  # names like a path: checked as registered envs


@pytest.mark.parametrize("path", named_paths())
def test_every_path_the_pages_name_exists(path):
    if path in ENV_IDS:
        import gymnasium as gym

        import pabal.env  # noqa: F401 (registers it)

        gym.spec(path)
    elif "*" in path:
        assert list(REPO.glob(path)), path
    elif not _placeholder(path):
        assert (REPO / path).exists(), path


def test_the_curves_command_draws_the_committed_runs(tmp_path):
    from pabal.cli.pabal import main

    (curves,) = {tuple(c) for c in COMMANDS if c[:2] == ["pabal", "curves"]}
    assert main([*curves[1:], "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 0


def test_the_env_and_shield_snippet_runs():
    (snippet,) = blocks("python", pages=("README.md",))
    scope: dict = {}
    exec(compile(snippet, "README.md", "exec"), scope)
    env, info = scope["env"], scope["info"]
    try:
        assert {"status", "n_active", "solve_ms"} <= set(info["shield"])
        named = re.findall(r"shield/\w+", snippet)
        assert named and set(named) <= set(env.metrics())
    finally:
        env.close()
