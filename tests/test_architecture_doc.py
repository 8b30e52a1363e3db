"""docs/architecture.md holds the channel table pabal.architecture_doc renders from `CHANNELS`,
and what its prose cites (files, config keys, names in the code) exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pydantic import BaseModel

from pabal import architecture_doc
from pabal.config import TrainConfig
from pabal.transport import keys
from pabal.transport.channels import CHANNELS, Channel

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "architecture.md"
TEXT = PAGE.read_text()
# The hand-written part: everything but the rendered table and the diagram.
PROSE = re.sub(
    r"^```.*?^```",
    "",
    TEXT.split(architecture_doc.BEGIN)[0] + TEXT.split(architecture_doc.END)[1],
    flags=re.M | re.S,
)
SPANS = sorted({" ".join(s.split()) for s in re.findall(r"`([^`]+)`", PROSE)})
# Paths in the repository (`owner/` is a prefix of metric names, `pabal/<run>/` a key).
TOP = {p.name for p in REPO.iterdir() if not p.name.startswith(".")}
PATHS = [s for s in SPANS if "/" in s and s.split("/")[0] in TOP and "<" not in s]
# Inline code that names something in the code: `Name`, `Class.attr`, `call(args)`.
NAMES = [
    s
    for s in SPANS
    if re.fullmatch(r"[A-Za-z_][\w.]*(\(.*\))?", s)
    and not re.search(r"\.(pt|json|py|md|csv)$", s)
    and s.split("(")[0].split(".")[0] not in TrainConfig.model_fields
]
CONFIG_KEYS = [
    s.split(":")[0]
    for s in SPANS
    if re.fullmatch(r"[a-z]+\.[a-z_]+(: \w+)?", s) and s.split(".")[0] in TrainConfig.model_fields
]


def test_the_channel_table_is_what_channels_render():
    assert architecture_doc.current(TEXT) == architecture_doc.render(), (
        "docs/architecture.md's channel table is out of date: "
        "run python -m pabal.architecture_doc --write"
    )
    assert architecture_doc.splice(TEXT, architecture_doc.render()) == TEXT


def test_every_channel_has_a_row():
    table = architecture_doc.render()
    for channel in Channel:
        assert f"| `{channel.value}` |" in table, channel


def test_every_addressed_channel_says_what_its_index_names():
    addressed = {c for c, s in CHANNELS.items() if s.addressed}
    assert set(architecture_doc.ADDRESSES) == addressed


def test_a_sender_keyed_channel_has_the_key_heartbeats_use():
    rendered = architecture_doc.key(Channel.HEARTBEAT, CHANNELS[Channel.HEARTBEAT])
    run = architecture_doc.RUN
    assert rendered == keys.heartbeat(run, "actor", 3).replace("actor/3", "<role>/<i>")


def test_a_new_addressed_channel_without_an_address_is_an_error(monkeypatch):
    monkeypatch.delitem(architecture_doc.ADDRESSES, Channel.WEIGHTS)
    with pytest.raises(ValueError, match="weights is addressed"):
        architecture_doc.render()


def test_the_first_sentence_of_a_docstring():
    class Doc:
        """One sentence, with `code`: more of it. Another sentence.

        A paragraph."""

    assert architecture_doc.first_sentence(Doc) == "One sentence, with `code`: more of it."


@pytest.mark.parametrize(
    "page",
    ["no markers\n", f"{architecture_doc.END}\n{architecture_doc.BEGIN}\n", TEXT + TEXT],
    ids=["none", "reversed", "twice"],
)
def test_a_page_without_one_pair_of_markers_is_refused(page):
    with pytest.raises(architecture_doc.StaleMarkers):
        architecture_doc.splice(page, "| table |\n")


def test_main_prints_or_writes_between_the_markers(tmp_path, capsys):
    assert architecture_doc.main([]) == 0
    assert capsys.readouterr().out == architecture_doc.render()
    out = tmp_path / "architecture.md"
    out.write_text(architecture_doc.splice(TEXT, "| stale |\n"))
    assert architecture_doc.main(["--write", str(out)]) == 0
    assert out.read_text() == TEXT
    out.write_text("no markers\n")
    assert architecture_doc.main(["--write", str(out)]) == 2
    assert "error" in capsys.readouterr().err


def test_the_page_cites_what_exists():
    assert len(PATHS) >= 30 and len(NAMES) >= 60 and len(CONFIG_KEYS) >= 10
    for path in PATHS:
        assert (REPO / path).exists(), path
    for target in re.findall(r"\]\(([^)#]+)\)", PROSE):
        assert (PAGE.parent / target).exists(), target


def test_the_names_it_cites_are_in_the_code_it_cites():
    cited = [REPO / p for p in PATHS if p.endswith(".py")]
    cited += [f for p in PATHS if p.endswith("/") for f in (REPO / p).glob("*.py")]
    code = "\n".join(f.read_text() for f in cited)
    for name in NAMES:
        for word in name.split("(")[0].split("."):
            assert re.search(rf"\b{re.escape(word)}\b", code), f"{name}: {word} in no cited file"


def test_the_config_keys_it_names_exist():
    for dotted in CONFIG_KEYS:
        section, name = dotted.split(".")
        model = TrainConfig.model_fields[section].annotation
        assert isinstance(model, type) and issubclass(model, BaseModel), dotted
        assert name in model.model_fields, dotted
