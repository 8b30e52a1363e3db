"""The configuration reference, docs/configuration.md, rendered from the models of pabal.config.

Every section model is a table of its keys, defaults and meanings (each field's
`description`); a model nested in a section (a learning-rate schedule, a cluster node, the TLS
files) is a section of its own. `python -m pabal.config_reference` prints the reference,
`--write` writes it to docs/configuration.md.
"""

from __future__ import annotations

import inspect
import sys
import textwrap
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import to_jsonable_python

from pabal import generated_docs
from pabal.config import TrainConfig

OUT = Path("docs/configuration.md")

HEADER = """\
# Configuration reference

A config is one YAML file of the sections below. Every section and every key is optional unless
marked required, and unknown keys are errors. Defaults are the paper's (Table 2) unless the
meaning says otherwise. `pabal-launch CONFIG --set section.key=value` overrides any key, its
value parsed as YAML; `--dry-run` prints the resolved config.

Rendered from the models in `pabal/config.py`, each field's `description`, by
`python -m pabal.config_reference --write`; `tests/test_config_reference.py` fails when this
file is out of date.
"""


@dataclass
class Section:
    """One model's table: where it sits in a config and, when one place alone has it, the
    default instance there (whose values the table's defaults are)."""

    model: type[BaseModel]
    paths: list[str]
    default: BaseModel | None
    children: set[str] = field(default_factory=set)  # fields with a section of their own


def nested_models(annotation: Any) -> list[tuple[type[BaseModel], bool]]:
    """The models an annotation holds, each with whether it is an item of a list."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [(annotation, False)]
    origin = typing.get_origin(annotation)
    found = []
    for arg in typing.get_args(annotation):
        for model, _ in nested_models(arg):
            found.append((model, origin in (list, tuple, set)))
    return found


def sections(root: type[BaseModel] = TrainConfig) -> list[Section]:
    """Every model reachable from `root`, in the order a reader meets them: each section, then
    the models nested in it."""
    found: list[Section] = []

    def visit(model: type[BaseModel], path: str, default: BaseModel | None) -> None:
        for section in found:
            if section.model is model:
                section.paths.append(path)
                section.default = None  # defaults differ between the places
                return
        section = Section(model, [path], default)
        found.append(section)
        for name, info in model.model_fields.items():
            for sub, listed in nested_models(info.annotation):
                value = getattr(default, name, None)
                section.children.add(name)
                child = f"{path}.{name}" if path else name
                visit(
                    sub, child + ("[]" if listed else ""), value if isinstance(value, sub) else None
                )

    visit(root, "", root())
    return found


def show(value: Any) -> str:
    """A value as YAML flow text: what one writes in a config."""
    if value is None or isinstance(value, bool):
        return yaml.safe_dump(value).split("\n")[0]
    if isinstance(value, float):  # YAML 1.1 reads 5e-05 as a string, 5.0e-05 as a number
        mantissa, e, exponent = repr(value).partition("e")
        return mantissa + ("" if "." in mantissa or not e else ".0") + e + exponent
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        plain = value and not any(c in value for c in ":{}[],#&*!|>'\"%@`")
        return value if plain and yaml.safe_load(value) == value else f'"{value}"'
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {show(v)}" for k, v in value.items()) + "}"
    return "[" + ", ".join(show(v) for v in value) + "]"


def default_cell(section: Section, name: str, info: FieldInfo, root: bool) -> str:
    if info.is_required():
        return "required"
    if section.default is not None:
        value = getattr(section.default, name)
    else:
        value = info.get_default(call_default_factory=True)
    if root and isinstance(value, BaseModel):
        return f"[below](#{name})"
    return f"`{show(to_jsonable_python(value))}`"


def cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def title(section: Section) -> str:
    if section.paths == [""]:
        return "The top level"
    return ", ".join(
        f"`{p[:-2]}` (each entry)" if p.endswith("[]") else f"`{p}`" for p in section.paths
    )


def intro(model: type[BaseModel]) -> str:
    doc = inspect.cleandoc(model.__doc__ or "")
    paragraphs = [" ".join(p.split()) for p in doc.split("\n\n") if p.strip()]
    return "\n\n".join(textwrap.fill(p, width=95) for p in paragraphs)


def render(root: type[BaseModel] = TrainConfig) -> str:
    parts = [HEADER]
    for section in sections(root):
        top = section.paths == [""]
        rows = ["| key | default | meaning |", "| --- | --- | --- |"]
        for name, info in section.model.model_fields.items():
            key = f"[`{name}`](#{name})" if top and name in section.children else f"`{name}`"
            meaning = cell(info.description or "")
            rows.append(f"| {key} | {default_cell(section, name, info, top)} | {meaning} |")
        parts.append(f"## {title(section)}\n\n{intro(section.model)}\n\n" + "\n".join(rows) + "\n")
    return "\n".join(parts)


def write(path: Path) -> str:
    path.write_text(render())
    return f"wrote {path}"


def main(argv: list[str] | None = None) -> int:
    what = "the configuration reference rendered from pabal/config.py"
    return generated_docs.main("pabal.config_reference", what, OUT, write, render, argv)


if __name__ == "__main__":
    sys.exit(main())
