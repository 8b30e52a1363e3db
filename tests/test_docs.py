"""The README documents every config field and the two set-up commands really exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pydantic import BaseModel

from pabal.config import TrainConfig

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def fields(model: type[BaseModel], prefix: str = "") -> list[str]:
    out = []
    for name, info in model.model_fields.items():
        out.append(prefix + name)
        sub = info.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            out += fields(sub, prefix + name + ".")
    return out


@pytest.mark.parametrize("path", fields(TrainConfig))
def test_every_config_field_is_in_the_reference(path):
    assert f"`{path.split('.')[-1]}`" in README, f"README config reference lacks {path}"


def test_quick_start_commands_are_make_targets():
    makefile = (REPO / "Makefile").read_text()
    for target in re.findall(r"^make (\w+)", README, re.M):
        assert re.search(rf"^{target}:", makefile, re.M), target
    assert "make test" in (REPO / ".ci" / "run").read_text()
