"""The worst second of a run's deadlines (mobets/run/deadlines.py: worst_window)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.run.deadlines import worst_window

PERIOD = 0.004


def _ticks(skips: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ticks a loop ran, each after the periods it skipped, and the deadlines missed."""
    k = np.cumsum(np.array(skips) + 1) - 1
    ran = np.zeros(k[-1] + 1, dtype=bool)
    ran[k] = True
    return k * PERIOD, np.array(skips, dtype=float), np.flatnonzero(~ran) * PERIOD


def test_a_burst_of_skips_is_found_where_it_was():
    skips = [0] * 2000
    for i in range(1500, 1700, 4):  # one deadline in five missed for a second, from ~6.4 s
        skips[i] = 1
    t, skipped, missed_at = _ticks(skips)
    worst = worst_window(t, skipped, PERIOD)
    assert worst["missed"] == 50 and worst["deadlines"] == 250  # a second's worth, run or missed
    assert missed_at[0] - 1.0 < worst["from_s"] <= missed_at[0]  # the burst's first is in it
    assert worst_window(np.array([]), np.array([]), PERIOD) is None


def test_a_freeze_is_counted_in_the_second_it_froze():
    """51 deadlines skipped at once (a 204 ms freeze) are in the second before the tick
    that skipped them, not after it."""
    skips = [0] * 2000
    skips[1800] = 51
    t, skipped, missed_at = _ticks(skips)
    worst = worst_window(t, skipped, PERIOD)
    assert worst["missed"] == 51 and worst["from_s"] <= missed_at[0] and worst["deadlines"] == 250


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 4), min_size=1, max_size=400), st.sampled_from([0.05, 0.2, 1.0]))
def test_the_worst_window_holds_the_most_missed_deadlines_of_any_on_the_grid(skips, window_s):
    t, skipped, missed_at = _ticks(skips)
    worst = worst_window(t, skipped, PERIOD, window_s)
    grid = np.arange(round(t[-1] / PERIOD) + 1) * PERIOD
    tol = 1e-9 * PERIOD
    each = [((missed_at >= a - tol) & (missed_at < a + window_s - tol)).sum() for a in grid]
    assert worst["missed"] == max(each)
    a = worst["from_s"]
    ran = ((t >= a - tol) & (t < a + window_s - tol)).sum()
    assert worst["deadlines"] == ran + worst["missed"]


def test_the_summary_tells_the_worst_second_beside_the_run_and_nothing_when_none_was_missed():
    from mobets.run.results import loop_line

    loop = {"ticks": 2383, "missed": 118, "lateness_us": {"p50": 1.0, "p99": 3900.0, "max": 9000.0},
            "achieved_rate_hz": 238.0, "cpu_percent": 42.0, "telemetry_dropped": 0,
            "worst_second": {"from_s": 8.8, "missed": 51, "deadlines": 250}}
    assert "118 missed (worst second 51 of 250, from t = 8.8 s), lateness" in loop_line({"loop": loop})
    quiet = {**loop, "missed": 0, "worst_second": {"from_s": 0.0, "missed": 0, "deadlines": 250}}
    assert "0 missed, lateness" in loop_line({"loop": quiet})
