"""`python -m pabal.runtime.router --config FILE [--print-config]`: the run's Zenoh router in
its own process.

It listens on `cluster.listen`; with TLS it requires every peer's certificate to come from the
cluster's CA, and with per-role certificates it allows each identity only its own channels
(`pabal.transport.acl`). `--print-config` prints those settings as a `zenohd` config instead,
for running the router yourself (deploy/zenoh-router.json5 explains).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from pabal.config import ClusterConfig, ConfigError, load_config
from pabal.runtime.signals import StopRequest
from pabal.transport.acl import access_control
from pabal.transport.zenoh_transport import tls_settings


def router_settings(c: ClusterConfig) -> dict[str, Any]:
    """The router's Zenoh settings: router mode, listening only on `cluster.listen`, no
    multicast scouting and no other router; mutual TLS and per-role access control as the
    cluster's `tls` asks."""
    settings: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(c.listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    if c.tls is not None:
        settings["transport"] = {"link": {"tls": tls_settings(c.tls, "router", listen=True)}}
        if c.tls.per_role:
            settings["access_control"] = access_control()
    return settings


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument(
        "--print-config", action="store_true", help="print the router's zenohd config and exit"
    )
    args = parser.parse_args(argv)
    try:
        c = load_config(args.config).cluster
    except ConfigError as exc:
        print(f"pabal router: error: {exc}", file=sys.stderr)
        return 2
    settings = router_settings(c)
    if args.print_config:
        print(json.dumps(settings, indent=2))
        return 0
    stop = StopRequest()
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(settings)))
    checks = " with per-role access control" if "access_control" in settings else ""
    print(f"router listening on {', '.join(c.listen)}{checks}", flush=True)
    launcher = os.getppid()
    while not stop and os.getppid() == launcher:  # also end if the launcher died
        time.sleep(0.2)
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
