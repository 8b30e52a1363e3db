"""Mutual TLS between network namespaces: pabal.testing.netns's cluster over tls/ endpoints,
and a stranger in a fourth namespace that tries to join without the cluster's certificate.

Skipped where namespaces cannot be made (not root, no iproute2, no kernel support) or openssl
is missing. About a minute on a loaded 2-core machine.
"""

from __future__ import annotations

import subprocess
import uuid
from pathlib import Path

import pytest
import yaml

from pabal.testing import netns as demo

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

UPDATES = 1000  # long enough that the last actor host to start still joins a fast run


@pytest.mark.timeout(240)
def test_cluster_trains_over_tls_across_namespaces_and_strangers_stay_out(tmp_path: Path) -> None:
    tag = uuid.uuid4().hex[:8]
    out = tmp_path / "netns"
    try:
        report = demo.run_demo(out, updates=UPDATES, timeout_s=150.0, tag=tag, tls=True)
    except demo.NetnsUnavailable as exc:
        pytest.skip(f"cannot run here: {exc}")
    summary = report.summary()
    print(summary)

    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert f"pabal-{tag}-" not in left, f"namespaces left behind:\n{left}"
    problems = report.problems(UPDATES)
    assert not problems, "\n".join([summary, *problems])

    cluster = yaml.safe_load((out / "cluster.yaml").read_text())["cluster"]
    endpoint = f"tls/{demo.SUBNET}.1:{demo.PORT}"
    assert cluster["listen"] == cluster["connect"] == [endpoint] and cluster["tls"]
    a, b, c, stranger_ns = report.namespaces
    assert report.placed["owner:0"] == a
    assert report.placed["actor:0"] == b and report.placed["actor:1"] == c
    assert stranger_ns not in report.placed.values()
    for actor in ("actor:0", "actor:1"):  # each remote actor follows the owner's weights
        versions = report.series(actor, "weight_version")
        assert versions[0] < UPDATES // 2 <= versions[-1], (actor, versions)
    assert report.transitions("delivered").keys() >= {"0", "1"}

    assert list(report.strangers) == list(demo.JOIN_ATTEMPTS)
    for how, outcome in report.strangers.items():
        assert outcome == "joined" if how == demo.MEMBER else outcome.startswith("refused"), how
    for proc, beat in report.snapshots[-1]["beats"].items():  # nothing of the stranger's got in
        assert not any(k.startswith("rejected/") for k in beat["counters"]), proc
