"""The fuzz soak (`pabal.testing.fuzz`) at a small count: a 2/1/2 cluster fed mutated copies of
its own traffic and generated messages on every key keeps training, restarts nothing, and
counts every payload it must refuse."""

from __future__ import annotations

import pytest

from pabal.testing import fuzz

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]


def test_a_small_fuzz_soak_leaves_the_run_training(tmp_path):
    result = fuzz.soak(tmp_path, messages=1500, seed=0, rate=300.0, window=5.0, min_rate=0.0)
    print(fuzz.report(result))
    assert result.published == 1500 and result.ok, result.problems
    assert not result.restarted
    assert result.ratios and all(r > 0 for r in result.ratios)  # updates rose in every window
    refused = sum(sum(c.values()) for c in result.expected.values())
    assert result.deliveries // 2 < refused <= result.deliveries  # most forgeries are refused
    assert set(result.expected) == {
        ("owner", 0),
        ("evaluator", 0),
        ("buffer", 0),
        ("learner", 1),
        ("actor", 0),
        ("actor", 1),
        fuzz.LAUNCHER,
    }
