"""Bundled configs and policies are found by name; a path that exists always wins, and a
missing path elsewhere is not silently replaced by a bundled file."""

from __future__ import annotations

from pathlib import Path

import pytest

from pabal.bundled import config_names, find_config, find_policy, policy_names
from pabal.inputs import InputError


def test_the_examples_and_the_policies_are_bundled() -> None:
    assert {"cluster", "single", "merge-2core"} <= set(config_names())
    assert set(policy_names()) == {"dsac-safe", "dsac-nosafe"}


@pytest.mark.parametrize("arg", ["cluster", "cluster.yaml", "configs/cluster.yaml"])
def test_a_config_by_name(arg: str, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # nothing of that name here
    assert find_config(arg).name == "cluster.yaml" and find_config(arg).is_file()


@pytest.mark.parametrize("arg", ["dsac-safe", "dsac-safe.pt", "policies/dsac-safe.pt"])
def test_a_policy_by_name(arg: str, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert find_policy(arg).name == "dsac-safe.pt" and find_policy(arg).is_file()


def test_a_file_that_exists_wins(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    Path("cluster.yaml").write_text("mode: single\n")
    assert find_config("cluster.yaml") == Path("cluster.yaml")


@pytest.mark.parametrize("arg", ["nope", "/elsewhere/cluster.yaml", "mine/cluster.yaml"])
def test_a_missing_path_is_an_error_that_lists_the_bundled(arg: str, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match=r"config not found \(bundled: .*cluster"):
        find_config(arg)
