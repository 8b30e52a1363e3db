"""The channel table's rules, as the in-process transport and the wire apply them."""

from __future__ import annotations

import pytest

from pabal.messages import Control
from pabal.transport.channels import CHANNELS, DROPPABLE, KEEP_LAST, Channel
from pabal.transport.inproc import InProcTransport
from pabal.wire import WIRE_TYPES


def test_every_type_a_channel_carries_or_answers_may_travel():
    for spec in CHANNELS.values():
        assert WIRE_TYPES[spec.message.__name__] is spec.message
        assert spec.reply is None or WIRE_TYPES[spec.reply.__name__] is spec.reply
    assert set(CHANNELS) == set(Channel)


def test_superseded_channels_may_be_dropped_and_requests_are_addressed():
    assert set(KEEP_LAST) <= DROPPABLE  # what a newer message replaces is never lost work
    for spec in CHANNELS.values():
        assert spec.reply is None or spec.addressed


@pytest.mark.parametrize("channel", list(Channel))
def test_the_inproc_transport_keeps_what_the_table_says(channel):
    transport = InProcTransport(queue_size=8)
    sub = transport.subscribe(channel)
    sent = [Control(str(i)) for i in range(12)]  # the in-process transport passes any object
    for message in sent:
        transport.publish(channel, message)
    keep = KEEP_LAST.get(channel)
    got = sub.drain()
    assert got == (sent[-keep:] if keep else sent[-8:])
    dropped = transport.counters().get(f"dropped/{channel.value}", 0)
    assert dropped == (0 if keep else 4)
