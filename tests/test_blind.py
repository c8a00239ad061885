"""The blind score's confidence intervals: Wilson score intervals on every proportion."""

from __future__ import annotations

import pytest

from mbwpipe.blind import score, wilson_interval
from mbwpipe.errors import InputError


def test_wilson_against_hand_computed_values():
    # k = 8, n = 10, z = 1.96: centre (0.8 + 0.19207) / 1.38415 = 0.71674, half 1.41599 * 0.16000 = 0.22656
    low, high = wilson_interval(8, 10)
    assert (round(low, 3), round(high, 3)) == (0.490, 0.943)
    assert wilson_interval(1, 2) == pytest.approx([0.0945, 0.9055], abs=1e-4)  # symmetric about 1/2
    assert wilson_interval(50, 100) == pytest.approx([0.4038, 0.5962], abs=1e-4)


def test_wilson_edge_cases():
    assert wilson_interval(0, 0) is None
    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(3.8415 / (10 + 3.8415), abs=1e-4)  # z² / (n + z²): 0.2775
    low, high = wilson_interval(10, 10)
    assert high == 1.0 and low == pytest.approx(10 / (10 + 3.8415), abs=1e-4)  # 0.7225
    assert wilson_interval(1, 1) == pytest.approx([0.2065, 1.0], abs=1e-4)
    for k, n in [(-1, 3), (4, 3), (0, -1)]:
        with pytest.raises(InputError, match="0 <= k <= n"):
            wilson_interval(k, n)


def _trial(seed, hidden, named, exact):
    return {"seed": seed, "truth": {"effects": [{"type": t, "variant": "default", "axes": ["x"],
                                                  "magnitude": {"m": 1.0}} for t in hidden]},
            "verdict": {"effect": named[0] if named else "none", "effects": named or ["none"], "axes": ["x"]},
            "exact": exact}


def test_score_gives_each_proportion_its_interval():
    trials = [_trial(0, ["creep"], ["creep"], True), _trial(1, ["creep"], ["drift"], False),
              _trial(2, [], [], True), _trial(3, [], ["drift"], False)]
    s = score(trials)
    assert s["exact_set"] == 0.5 and s["exact_set_ci95"] == wilson_interval(2, 4)
    assert s["single_effect_exact_ci95"] == wilson_interval(1, 2) and s["compound_exact_ci95"] is None
    assert s["false_alarms_on_none"] == 0.5 and s["false_alarms_on_none_ci95"] == wilson_interval(1, 2)
    assert s["open_set_named_known_ci95"] is None and s["n_open_set"] == 0
    creep, drift = s["per_effect"]["creep"], s["per_effect"]["drift"]
    assert creep["recall_ci95"] == wilson_interval(1, 2) and creep["precision_ci95"] == [wilson_interval(1, 1)[0], 1.0]
    assert drift["recall_ci95"] is None and drift["precision"] == 0.0 and drift["precision_ci95"][0] == 0.0
