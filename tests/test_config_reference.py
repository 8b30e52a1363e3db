"""docs/configuration.md is what pabal.config_reference renders from the config models, and
every field of those models says what it means."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from pabal import config_reference
from pabal.config import TrainConfig

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO / "docs" / "configuration.md"
SECTIONS = config_reference.sections()
FIELDS = [
    (section.paths[0], name, info)
    for section in SECTIONS
    for name, info in section.model.model_fields.items()
]


def test_the_reference_is_what_the_models_render():
    assert REFERENCE.read_text() == config_reference.render(), (
        "docs/configuration.md is out of date: run python -m pabal.config_reference --write"
    )


@pytest.mark.parametrize(
    "info", [f[2] for f in FIELDS], ids=[f"{p}.{n}".lstrip(".") for p, n, _ in FIELDS]
)
def test_every_field_has_a_description(info):
    assert info.description and info.description.strip(), "Field(description=...) is missing"


def test_every_model_is_a_section():
    models = {s.model.__name__ for s in SECTIONS}
    assert models >= {"TrainConfig", "RunConfig", "OwnerConfig", "LrSchedule", "NodeConfig"}
    assert {"TlsConfig", "ClusterConfig"} <= models
    paths = [p for s in SECTIONS for p in s.paths]
    assert {"algo.actor_lr", "algo.critic_lr", "algo.alpha_lr", "cluster.nodes[]"} <= set(paths)
    assert "cluster.tls" in paths


def test_defaults_are_the_resolved_config():
    """A table's defaults are what `--dry-run` shows: the combine's own keys filled in."""
    text = config_reference.render()
    owner = text.split("## `owner`")[1].split("\n## ")[0]
    assert "| `rounds_in_flight` | `2` |" in owner
    assert "| `max_staleness` | `null` |" in owner
    default = TrainConfig().model_dump(mode="json")
    assert f"| `name` | `{default['run']['name']}` |" in text
    assert "| `start` | required |" in text


@pytest.mark.parametrize(
    "value", [None, True, 0, 1_000_000, 5e-05, 0.99, "gelu", "buffer:*", "tcp/127.0.0.1:7447"]
)
def test_shown_values_read_back_as_yaml(value):
    assert yaml.safe_load(config_reference.show(value)) == value
    nested = {"roles": [value, "actor:0-2"], "lr": {"start": value}}
    assert yaml.safe_load(config_reference.show(nested)) == nested


def test_main_prints_or_writes(tmp_path, capsys):
    assert config_reference.main([]) == 0
    assert capsys.readouterr().out == config_reference.render()
    out = tmp_path / "configuration.md"
    assert config_reference.main(["--write", str(out)]) == 0
    assert out.read_text() == config_reference.render()
