"""`python -m pabal.runtime.worker --config FILE --role ROLE --index I [--also ROLE:I]`: one
PABAL process.

Opens its own Zenoh session (never inherited across fork), builds its roles (the parameter
owner's process also hosts learner 0: `pabal.config.processes`), and loops: step each role,
answer queries, heartbeat for each, until a `stop` control message or SIGTERM. On the way out
the roles finish cleanly (the parameter owner writes its final checkpoint).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pabal.config import ROLES, ConfigError, TrainConfig, load_config
from pabal.messages import FINISH, Control
from pabal.runtime.drivers import host
from pabal.runtime.signals import StopRequest
from pabal.runtime.supervisor import BAD_INPUT_EXIT
from pabal.runtime.telemetry import Heartbeater
from pabal.transport.base import Channel, Subscription
from pabal.transport.hosted import HostedTransport
from pabal.transport.zenoh_transport import ZenohTransport, session_config, tls_settings

# An idle process wakes when anything arrives, and at least this often.
IDLE_WAIT_S = 0.05


def client_transport(
    cfg: TrainConfig, sender: str, identity: str, remote_only: bool = False
) -> ZenohTransport:
    """A Zenoh client session to the run's router, under the run's key prefix, presenting
    `identity`'s certificate when the cluster uses TLS."""
    c = cfg.cluster
    tls = tls_settings(c.tls, identity) if c.tls is not None else None
    conf = session_config("client", connect=c.endpoints, tls=tls)
    return ZenohTransport(conf, run=cfg.run.name, sender=sender, remote_only=remote_only)


def serve(cfg: TrainConfig, procs: list[tuple[str, int]], restarts: int) -> int:
    stop = StopRequest()
    launcher = os.getppid()
    name = f"{procs[0][0]}-{procs[0][1]}"
    session = client_transport(cfg, name, procs[0][0], remote_only=len(procs) > 1)
    transport = HostedTransport(session) if len(procs) > 1 else session
    control: Subscription[Control] = transport.subscribe(Channel.CONTROL)
    # The process's transport counters go with its first role's heartbeats only.
    hearts = [
        Heartbeater(transport, r, i, restarts, with_transport=n == 0)
        for n, (r, i) in enumerate(procs)
    ]
    for heart in hearts:
        heart.beat({}, state="starting")  # visible at once, before the (slower) role build
    try:
        drivers = host(cfg, procs, transport, restarts)
    except ConfigError as exc:  # e.g. env kwargs the env rejects: a restart cannot mend it
        print(f"pabal worker: error: {exc}", flush=True)
        transport.close()
        return BAD_INPUT_EXIT
    final = False  # stopped at the budget, as opposed to interrupted
    try:
        while not stop:
            did = False
            for driver in drivers:
                did = driver.step() or did
            transport.pump()
            commands = control.drain()
            if any(c.ends_run for c in commands):
                final = any(c.command == FINISH for c in commands)
                break
            if os.getppid() != launcher:  # the launcher died without stopping us
                print(f"{name}: launcher gone; stopping", flush=True)
                break
            for heart, driver in zip(hearts, drivers, strict=True):
                heart.maybe_beat(driver.counters())
            if not did:
                transport.wait(IDLE_WAIT_S)
        for heart, driver in zip(hearts, drivers, strict=True):
            heart.beat(driver.counters(), state="stopping")
        for heart, driver in zip(hearts, drivers, strict=True):
            driver.finish(final)
            heart.beat(driver.counters(), state="stopped")
    finally:
        transport.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--role", choices=ROLES, required=True)
    parser.add_argument("--index", type=int, default=0)
    parser.add_argument("--restarts", type=int, default=0)
    parser.add_argument(
        "--also", action="append", default=[], type=_proc, help="another role:index to host"
    )
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"pabal worker: error: {exc}", file=sys.stderr)
        return 2
    return serve(cfg, [(args.role, args.index), *args.also], args.restarts)


def _proc(spec: str) -> tuple[str, int]:
    role, _, index = spec.partition(":")
    if role not in ROLES or not index.isdigit():
        raise argparse.ArgumentTypeError(f"{spec!r}: expected ROLE:INDEX")
    return role, int(index)


if __name__ == "__main__":
    sys.exit(main())
