"""`python -m pabal.runtime.router --config FILE`: the run's Zenoh router in its own process.

It listens on `cluster.listen`; with TLS it requires every peer's certificate to come from the
cluster's CA, and with per-role certificates it allows each identity only its own channels
(`pabal.transport.acl`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import zenoh

from pabal.config import ConfigError, load_config
from pabal.runtime.signals import StopRequest
from pabal.transport.acl import access_control
from pabal.transport.zenoh_transport import session_config, tls_settings


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, required=True)
    args = parser.parse_args(argv)
    try:
        c = load_config(args.config).cluster
    except ConfigError as exc:
        print(f"pabal router: error: {exc}", file=sys.stderr)
        return 2
    tls = tls_settings(c.tls, "router", listen=True) if c.tls is not None else None
    acl = access_control() if c.tls is not None and c.tls.per_role else None
    stop = StopRequest()
    session = zenoh.open(session_config("router", listen=c.listen, tls=tls, access_control=acl))
    checks = " with per-role access control" if acl else ""
    print(f"router listening on {', '.join(c.listen)}{checks}", flush=True)
    launcher = os.getppid()
    while not stop and os.getppid() == launcher:  # also end if the launcher died
        time.sleep(0.2)
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
