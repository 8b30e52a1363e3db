"""`python -m pabal.runtime.worker --config FILE --role ROLE --index I`: one PABAL process.

Opens its own Zenoh session (never inherited across fork), builds its role, and loops:
step the role, answer queries, heartbeat, until a `stop` control message or SIGTERM. On the
way out the role finishes cleanly (the parameter owner writes its final checkpoint).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pabal.config import ROLES, ConfigError, TrainConfig, load_config
from pabal.messages import Control
from pabal.runtime.drivers import make_driver
from pabal.runtime.signals import StopRequest
from pabal.runtime.telemetry import Heartbeater
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config

# An idle process wakes when anything arrives, and at least this often.
IDLE_WAIT_S = 0.05


def client_transport(cfg: TrainConfig, sender: str) -> ZenohTransport:
    """A Zenoh client session to the run's router, under the run's key prefix."""
    c = cfg.cluster
    tls = None
    if c.tls is not None:
        tls = {
            "root_ca_certificate": str(c.tls.ca),
            "connect_certificate": str(c.tls.cert),
            "connect_private_key": str(c.tls.key),
            "enable_mtls": True,
        }
    conf = session_config("client", connect=c.endpoints, tls=tls)
    return ZenohTransport(conf, run=cfg.run.name, sender=sender)


def serve(cfg: TrainConfig, role: str, index: int, restarts: int) -> int:
    stop = StopRequest()
    launcher = os.getppid()
    transport = client_transport(cfg, f"{role}-{index}")
    control = transport.subscribe(Channel.CONTROL)
    heart = Heartbeater(transport, role, index, restarts)
    heart.beat({}, state="starting")  # visible at once, before the (slower) role build
    driver = make_driver(cfg, role, index, transport, restarts)
    try:
        while not stop:
            did = driver.step()
            transport.pump()
            commands: list[Control] = control.drain()
            if any(c.command == "stop" for c in commands):
                break
            if os.getppid() != launcher:  # the launcher died without stopping us
                print(f"{role}:{index}: launcher gone; stopping", flush=True)
                break
            heart.maybe_beat(driver.counters())
            if not did:
                transport.wait(IDLE_WAIT_S)
        heart.beat(driver.counters(), state="stopping")
        driver.finish()
        heart.beat(driver.counters(), state="stopped")
    finally:
        transport.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--role", choices=ROLES, required=True)
    parser.add_argument("--index", type=int, default=0)
    parser.add_argument("--restarts", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"pabal worker: error: {exc}", file=sys.stderr)
        return 2
    return serve(cfg, args.role, args.index, args.restarts)


if __name__ == "__main__":
    sys.exit(main())
