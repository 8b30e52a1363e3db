"""The default reward ranks outcomes the way the task does; the literal reading does not.

Scripted drivers (pabal.testing.scripted) drive fixed medium-traffic scenes; each driver's
mean discounted return (gamma 0.99) is taken over the scenes where it ended as its name says.
"""

import pytest

import pabal.env  # noqa: F401  (registers the env)
from pabal.testing.scripted import ranking

pytestmark = pytest.mark.sumo
SCENES = range(100, 108)
FAILURES = ("lane_end", "stop", "off_road", "collide")


def returns(reading: str, safety: bool) -> dict[str, float]:
    ranked = ranking(reading, safety, SCENES)
    assert all(n > 0 for _, n in ranked.values()), ranked  # every driver did what it is for
    return {name: mean for name, (mean, _) in ranked.items()}


@pytest.mark.parametrize("safety", [True, False])
def test_default_reward_ranks_merges_above_failures(safety):
    r = returns("task", safety)
    assert r["clean"] > r["late"] > max(r[f] for f in FAILURES), r


def test_literal_reading_pays_more_for_the_lane_end_than_for_a_merge():
    r = returns("paper", True)
    assert r["lane_end"] > r["clean"], r
