"""Mutual TLS: a cluster trains over tls/ endpoints; a peer without our certificate cannot join."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from pabal.testing.ports import free_port

from .test_cluster import cluster_file, launch

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    ours = tmp_path_factory.mktemp("ours")
    rogue = tmp_path_factory.mktemp("rogue")
    for out in (ours, rogue):
        subprocess.run(
            [str(REPO / "deploy" / "make-certs.sh"), str(out), "localhost"],
            check=True,
            capture_output=True,
        )
    return ours, rogue


def tls_client(endpoint: str, certs: Path, ca: Path) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("connect/timeout_ms", "3000")
    tls = {
        "root_ca_certificate": str(ca / "ca.pem"),
        "enable_mtls": True,
        "connect_certificate": str(certs / "node.pem"),
        "connect_private_key": str(certs / "node.key"),
    }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


def test_tls_cluster_trains_and_refuses_strangers(tmp_path, certs):
    ours, rogue = certs
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    tls = {
        "ca": str(ours / "ca.pem"),
        "cert": str(ours / "node.pem"),
        "key": str(ours / "node.key"),
    }
    path, _ = cluster_file(tmp_path, updates=150, cluster={"listen": [endpoint], "tls": tls})
    proc = launch(path)
    try:
        member = None
        deadline = time.monotonic() + 60
        while member is None and time.monotonic() < deadline:  # wait for the router
            try:
                member = tls_client(endpoint, ours, ours)  # our CA, our certificate: accepted
            except zenoh.ZError:
                time.sleep(0.5)
        assert member is not None, "a member with our certificate could not connect"
        member.close()
        with pytest.raises(zenoh.ZError):
            tls_client(endpoint, rogue, ours)  # a certificate from another CA
        plain = zenoh.Config()
        plain.insert_json5("mode", '"client"')
        plain.insert_json5("connect/endpoints", json.dumps([f"tcp/localhost:{port}"]))
        plain.insert_json5("connect/timeout_ms", "2000")
        with pytest.raises(zenoh.ZError):
            zenoh.open(plain)  # no TLS at all
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "learner/critic_loss" in (tmp_path / "runs" / "c" / "metrics.csv").read_text()
