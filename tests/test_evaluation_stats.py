"""Wilson interval against hand-computed values and its invariants."""

from __future__ import annotations

import pytest

from unified_vla.evaluation.stats import summarize, wilson_interval


def test_wilson_matches_hand_computed_values():
    # 8/10: centre (0.8 + 1.96^2/20) / (1 + 1.96^2/10), half-width 1.96 sqrt(.016 + 1.96^2/400) / (...)
    low, high = wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-4) and high == pytest.approx(0.9433, abs=1e-4)
    low, high = wilson_interval(0, 20)
    assert low == 0.0 and high == pytest.approx(0.1611, abs=1e-4)
    low, high = wilson_interval(100, 100)
    assert high == 1.0 and low == pytest.approx(0.9630, abs=1e-4)


def test_wilson_invariants():
    for n in (1, 7, 100):
        for k in range(n + 1):
            low, high = wilson_interval(k, n)
            assert 0.0 <= low <= k / n <= high <= 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


def test_summary_breaks_down_by_instruction():
    episodes = [{"instruction": "a", "success": True}] * 3 + [{"instruction": "b", "success": False}] * 1
    out = summarize(episodes)
    assert out["episodes"] == 4 and out["successes"] == 3 and out["success_rate"] == 0.75
    assert out["per_instruction"]["a"]["success_rate"] == 1.0
    assert out["per_instruction"]["b"]["successes"] == 0
    assert out["ci95"] == list(wilson_interval(3, 4))
