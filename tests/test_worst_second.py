"""The worst second of a run's deadlines (mobets/run/deadlines.py: worst_window)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.run.deadlines import worst_window

PERIOD = 0.004


def _ticks(skips: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The ticks a loop ran, each after the periods it skipped."""
    k = np.cumsum(np.array(skips) + 1) - 1
    return k * PERIOD, np.array(skips, dtype=float)


def test_a_burst_of_skips_is_found_where_it_was():
    skips = [0] * 2000
    for i in range(1500, 1700, 4):  # every fifth deadline missed for 1 s, at ~6.4 s
        skips[i] = 1
    t, skipped = _ticks(skips)
    worst = worst_window(t, skipped)
    assert worst["missed"] == 50 and abs(worst["from_s"] - t[1500]) < 1.0
    assert worst["deadlines"] == 250  # a second's worth, missed or run
    assert worst_window(np.array([]), np.array([])) is None


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 4), min_size=1, max_size=400), st.sampled_from([0.05, 0.2, 1.0]))
def test_the_worst_window_is_the_most_any_window_from_a_tick_skipped(skips, window_s):
    t, skipped = _ticks(skips)
    worst = worst_window(t, skipped, window_s)
    each = [skipped[(t >= a) & (t < a + window_s)].sum() for a in t]
    assert worst["missed"] == max(each)
    i = int(np.flatnonzero(t == worst["from_s"])[0])
    assert worst["missed"] == each[i]
    assert worst["deadlines"] == ((t >= t[i]) & (t < t[i] + window_s)).sum() + worst["missed"]


def test_the_summary_tells_the_worst_second_beside_the_run_and_nothing_when_none_was_missed():
    from mobets.run.results import loop_line

    loop = {"ticks": 2383, "missed": 118, "lateness_us": {"p50": 1.0, "p99": 3900.0, "max": 9000.0},
            "achieved_rate_hz": 238.0, "cpu_percent": 42.0, "telemetry_dropped": 0,
            "worst_second": {"from_s": 9.0, "missed": 51, "deadlines": 301}}
    assert "118 missed (worst second 51 of 301, from t = 9.0 s), lateness" in loop_line({"loop": loop})
    quiet = {**loop, "missed": 0, "worst_second": {"from_s": 0.0, "missed": 0, "deadlines": 250}}
    assert "0 missed, lateness" in loop_line({"loop": quiet})
