"""Mutual TLS with per-role certificates: a cluster trains over tls/ endpoints; a peer without
our CA's certificate cannot join; one with an actor's certificate cannot publish weights."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from pabal.config import TlsConfig
from pabal.testing.ports import free_port
from pabal.transport import keys
from pabal.transport.base import Channel
from pabal.transport.zenoh_transport import ZenohTransport, session_config, tls_settings

from .test_cluster import cluster_file, launch

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
RUN = "c"
EXIT_INTERRUPTED = 130  # pabal-launch after Ctrl-C, with a final checkpoint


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


def per_role(certs: Path) -> TlsConfig:
    return TlsConfig(ca=certs / "ca.pem", cert=certs / "{role}.pem", key=certs / "{role}.key")


def tls_client(endpoint: str, certs: Path, ca: Path, identity: str) -> zenoh.Session:
    tls = tls_settings(per_role(certs).model_copy(update={"ca": ca / "ca.pem"}), identity)
    return zenoh.open(session_config("client", [endpoint], connect_timeout_ms=3000, tls=tls))


def connect_when_up(endpoint: str, certs: Path, identity: str) -> zenoh.Session:
    deadline = time.monotonic() + 60
    while True:  # wait for the router
        try:
            return tls_client(endpoint, certs, certs, identity)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def tls_heartbeats(endpoint: str, certs: Path, seconds: float) -> dict:
    """The latest heartbeat of every process, heard with the monitor's certificate."""
    conf = session_config("client", [endpoint], tls=tls_settings(per_role(certs), "monitor"))
    t = ZenohTransport(conf, run=RUN, sender="probe")
    sub = t.subscribe_key(keys.all_heartbeats(RUN), Channel.HEARTBEAT)
    time.sleep(seconds)
    latest = {(hb.role, hb.index): hb for hb in sub.drain()}
    t.close()
    return latest


def rejected(counters: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in counters.items() if k.startswith("rejected/") and v}


PROCESSES = [("owner", 0), ("learner", 1), ("actor", 0), ("evaluator", 0), ("buffer", 0)]


def counted(beats: dict) -> bool:
    """Every process heard from, and the buffer has counted the actor's garbage."""
    return set(PROCESSES) <= set(beats) and bool(rejected(beats[("buffer", 0)].counters))


def test_tls_cluster_trains_and_refuses_strangers_and_forgers(tmp_path, certs):
    ours, rogue = certs
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    tls = {k: str(v) for k, v in per_role(ours).model_dump().items()}
    path, _ = cluster_file(
        tmp_path,
        updates=10**6,  # trains until the checks are done, then stopped with Ctrl-C
        cluster={"listen": [endpoint], "tls": tls},
        topology={"learners": 2},
    )
    proc = launch(path)
    try:
        connect_when_up(endpoint, ours, "monitor").close()  # our CA and certificate: accepted
        with pytest.raises(zenoh.ZError):
            tls_client(endpoint, rogue, ours, "actor")  # a certificate from another CA
        plain = session_config("client", [f"tcp/localhost:{port}"], connect_timeout_ms=2000)
        with pytest.raises(zenoh.ZError):
            zenoh.open(plain)  # no TLS at all
        # An actor's certificate: what it may send gets through (garbage on the transitions
        # key, counted by the buffer); weights, policy and gradients are dropped by the router.
        actor = connect_when_up(endpoint, ours, "actor")
        owned = [(Channel.WEIGHTS, 1), (Channel.POLICY, None), (Channel.GRADIENTS, None)]
        time.sleep(1.0)  # the router has the declarations before anything is put
        for channel, index in [(Channel.TRANSITIONS, 0), *owned]:
            actor.put(keys.key(RUN, channel, index), b"forged")
        deadline = time.monotonic() + 30
        beats = tls_heartbeats(endpoint, ours, 2.0)
        while not counted(beats) and time.monotonic() < deadline:
            beats = tls_heartbeats(endpoint, ours, 2.0)
        actor.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=120)
    assert proc.returncode == EXIT_INTERRUPTED, out
    assert rejected(beats[("buffer", 0)].counters) == {"rejected/transitions": 1}
    for process in PROCESSES[:-1]:
        assert not rejected(beats[process].counters), (process, beats[process].counters)
    assert "learner/critic_loss" in (tmp_path / "runs" / "c" / "metrics.csv").read_text()
