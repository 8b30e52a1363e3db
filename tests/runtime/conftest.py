"""Helpers for tests that use real Zenoh sessions and real processes on loopback."""

from __future__ import annotations

import pytest
import zenoh

from pabal.testing.ports import free_port
from pabal.transport.zenoh_transport import ZenohTransport, session_config


@pytest.fixture
def router():
    """A Zenoh router on a free loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(session_config("router", listen=[endpoint]))
    yield endpoint
    session.close()


@pytest.fixture
def client(router):
    opened: list[ZenohTransport] = []

    def make(run: str = "test-run", sender: str = "t", remote_only: bool = False) -> ZenohTransport:
        conf = session_config("client", connect=[router])
        t = ZenohTransport(conf, run=run, sender=sender, remote_only=remote_only)
        opened.append(t)
        return t

    yield make
    for t in opened:
        t.close()
