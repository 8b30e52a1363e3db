"""`python -m pabal.runtime.router --listen ENDPOINT...`: a Zenoh router in its own process."""

from __future__ import annotations

import argparse
import os
import time

import zenoh

from pabal.runtime.signals import StopRequest
from pabal.transport.zenoh_transport import session_config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--listen", action="append", required=True)
    parser.add_argument("--tls-ca")
    parser.add_argument("--tls-cert")
    parser.add_argument("--tls-key")
    args = parser.parse_args(argv)
    tls = None
    if args.tls_ca:
        tls = {
            "root_ca_certificate": args.tls_ca,
            "listen_certificate": args.tls_cert,
            "listen_private_key": args.tls_key,
            "enable_mtls": True,
            "connect_certificate": args.tls_cert,
            "connect_private_key": args.tls_key,
        }
    stop = StopRequest()
    session = zenoh.open(session_config("router", listen=args.listen, tls=tls))
    print(f"router listening on {', '.join(args.listen)}", flush=True)
    launcher = os.getppid()
    while not stop and os.getppid() == launcher:  # also end if the launcher died
        time.sleep(0.2)
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
