"""The channel table of docs/architecture.md, rendered from `CHANNELS` in pabal.transport.channels.

One row per channel: what it carries (the message types and the first sentence of each one's
docstring), who sends and who receives it, its Zenoh key, its delivery rules and what refuses a
message no process of the run could have sent. The table sits between two marker comments of
docs/architecture.md; the rest of the page is written by hand. `python -m pabal.architecture_doc`
prints the table, `--write` puts it between the markers.
"""

from __future__ import annotations

import inspect
import re
import sys
from functools import partial
from pathlib import Path

from pabal import generated_docs
from pabal.config import ROLES
from pabal.transport import keys
from pabal.transport.channels import CHANNELS, Channel, ChannelSpec

OUT = Path("docs/architecture.md")
BEGIN = "<!-- channels: begin (rendered by python -m pabal.architecture_doc --write) -->"
END = "<!-- channels: end -->"
RUN = "<run>"

# What the index of an addressed channel's key names (`ChannelSpec.addressed`).
ADDRESSES: dict[Channel, str] = {
    Channel.TRANSITIONS: "buffer",
    Channel.BATCH: "buffer",
    Channel.WEIGHTS: "group",  # a sync learner group (pabal/roles/rounds.py)
}
# Channels published on a key per sender (`Transport.publish_key`) rather than per channel.
SENDER_KEYED: dict[Channel, str] = {Channel.HEARTBEAT: "<role>/<i>"}


class StaleMarkers(ValueError):
    """The page lacks the markers, or holds them out of order or more than once."""


def first_sentence(cls: type) -> str:
    """The first sentence of a class's docstring, on one line."""
    doc = " ".join((inspect.getdoc(cls) or "").split())
    return re.split(r"(?<=\.)\s+(?=[A-Z`])", doc, maxsplit=1)[0] if doc else ""


def who(names: tuple[str, ...]) -> str:
    """Roles and identities, the whole of `ROLES` said as such."""
    rest = [n for n in names if n not in ROLES]
    if set(ROLES) <= set(names):
        return ", ".join(["every role", *rest])
    return ", ".join(names)


def key(channel: Channel, spec: ChannelSpec) -> str:
    base = keys.key(RUN, channel)
    if channel in SENDER_KEYED:
        return f"{base}/{SENDER_KEYED[channel]}"
    if not spec.addressed:
        return base
    if channel not in ADDRESSES:
        raise ValueError(f"{channel.value} is addressed: say what its index names in ADDRESSES")
    return f"{base}/<{ADDRESSES[channel]}>"


def carries(spec: ChannelSpec) -> str:
    parts = [f"`{spec.message.__name__}`: {first_sentence(spec.message)}"]
    if spec.reply is not None:
        parts.append(f"Answered with `{spec.reply.__name__}`: {first_sentence(spec.reply)}")
    return " ".join(parts)


def delivery(spec: ChannelSpec) -> str:
    if spec.reply is not None:  # congestion is the publishers' rule
        return (
            "query, addressed: one answer, from the instance asked" if spec.addressed else "query"
        )
    rules = ["pub/sub, addressed" if spec.addressed else "pub/sub, broadcast"]
    if spec.keep_last is not None:
        rules.append(f"keep last {spec.keep_last}: older ones superseded")
    rules.append(
        "dropped under congestion" if spec.droppable else "the sender blocks under congestion"
    )
    return "; ".join(rules)


def checked_by(spec: ChannelSpec) -> str:
    """What refuses a message of this channel on receipt (`ChannelSpec.fault`)."""
    check = spec.meaning
    if check is None:
        types = [spec.message] + ([spec.reply] if spec.reply is not None else [])
        return ", ".join(f"`{t.__name__}.fault`" for t in types)
    if isinstance(check, partial):
        args = ", ".join(f"{k}={v!r}" for k, v in check.keywords.items())
        return f"`{check.func.__qualname__}({args})`"
    return f"`{getattr(check, '__qualname__', repr(check))}`"


def cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def render() -> str:
    """The table, with the line that says where it comes from."""
    rows = [
        "| channel | carries | sent by (asks) | received by (answers) | key | delivery "
        "| refused by |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for channel, spec in CHANNELS.items():
        cells = [
            f"`{channel.value}`",
            carries(spec),
            who(spec.senders),
            who(spec.receivers),
            f"`{key(channel, spec)}`",
            delivery(spec),
            checked_by(spec),
        ]
        rows.append("| " + " | ".join(cell(c) for c in cells) + " |")
    return "\n".join(rows) + "\n"


def splice(page: str, table: str) -> str:
    """`page` with `table` between its markers (the markers kept)."""
    if page.count(BEGIN) != 1 or page.count(END) != 1 or page.index(BEGIN) > page.index(END):
        raise StaleMarkers(f"expected one {BEGIN!r} and, after it, one {END!r}")
    head, rest = page.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{table}{END}{tail}"


def current(page: str) -> str:
    """The table a page holds between its markers."""
    return page.split(BEGIN, 1)[1].split(END, 1)[0].removeprefix("\n")


def write(path: Path) -> str:
    path.write_text(splice(path.read_text(), render()))
    return f"wrote the channel table of {path}"


def main(argv: list[str] | None = None) -> int:
    what = "the channel table rendered from pabal/transport/channels.py"
    return generated_docs.main("pabal.architecture_doc", what, OUT, write, render, argv)


if __name__ == "__main__":
    sys.exit(main())
