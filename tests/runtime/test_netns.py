"""One cluster across three network namespaces, connected only through Zenoh TCP on veth links.

The setup, the run and the probe are pabal.testing.netns's; this test runs it as root and
checks what it saw. Skipped where namespaces cannot be made (not root, no iproute2, no kernel
support). About 20 s on an idle 2-core machine; the generous timeouts are for a loaded one.
"""

from __future__ import annotations

import subprocess
import uuid
from pathlib import Path

import pytest

from pabal.testing import netns as demo

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

UPDATES = 1000  # long enough that the last actor host to start still joins a fast run


@pytest.mark.timeout(180)
def test_cluster_across_three_namespaces(tmp_path: Path) -> None:
    tag = uuid.uuid4().hex[:8]
    try:
        report = demo.run_demo(tmp_path / "netns", updates=UPDATES, timeout_s=120.0, tag=tag)
    except demo.NetnsUnavailable as exc:
        pytest.skip(f"network namespaces unavailable: {exc}")
    summary = report.summary()
    print(summary)

    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert f"pabal-{tag}-" not in left, f"namespaces left behind:\n{left}"
    problems = report.problems(UPDATES)
    assert not problems, "\n".join([summary, *problems])

    a, b, c = report.namespaces
    assert report.placed["owner:0"] == a and report.placed["learner:0"] == a
    assert report.placed["actor:0"] == b and report.placed["actor:1"] == c
    # Weights advance: the owner's version moves and each remote actor follows it.
    updates = report.series("owner:0", "updates")
    assert updates[0] < UPDATES <= updates[-1]
    for actor in ("actor:0", "actor:1"):
        versions = report.series(actor, "weight_version")
        assert versions[0] < UPDATES // 2 <= versions[-1], (actor, versions)
    # Transitions arrive: both remote actors' chunks crossed the router while the buffer
    # listened, and it stored more than either actor stepped, so it holds both actors' data.
    delivered = report.transitions("delivered")
    assert delivered.get("0", 0) > 0 and delivered.get("1", 0) > 0, delivered
    steps = [report.final(f"actor:{i}", "env_steps") for i in (0, 1)]
    assert max(steps) < report.final("buffer:0", "inserted") <= sum(steps)
    assert report.checkpoint_version >= UPDATES
