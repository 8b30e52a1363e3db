"""libsumo and the sumo binaries must be one SUMO release, or the env refuses to start."""

from __future__ import annotations

import pytest

from pabal.env import sim


@pytest.mark.parametrize(
    ("versions", "refused"),
    [
        ({"libsumo": "1.28.0", "eclipse-sumo": "1.28.0"}, False),
        ({"libsumo": "1.28.0", "eclipse-sumo": "1.28.1"}, False),  # a patch release: one release
        ({"libsumo": "1.28.0", "eclipse-sumo": "1.29.0"}, True),
    ],
)
def test_two_sumo_releases_are_refused(monkeypatch, versions, refused) -> None:
    monkeypatch.setattr(sim.metadata, "version", versions.__getitem__)
    sim.check_one_release.cache_clear()
    try:
        if refused:
            with pytest.raises(sim.SumoError, match="two SUMO releases"):
                sim.check_one_release()
        else:
            sim.check_one_release()
    finally:
        sim.check_one_release.cache_clear()
