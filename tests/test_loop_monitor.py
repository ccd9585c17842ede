"""The parent's view of a running loop: missed periods and held reads from the rows, the
rate, and warnings that come at most once per interval.

rows_for() writes each row's `skipped` from the gaps in its ticks, as the loop does
(tests/test_control_loop.py checks the loop's side of that)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mobets.loop.monitor import LoopMonitor
from mobets.loop.rows import SLICES, WIDTH

RATE = 500.0


def rows_for(ticks, *, after: int | None = None, mono0: float = 100.0, fresh=None, lateness=None,
             e1=0.0, hold=None) -> np.ndarray:
    """Rows for these ticks; `after` is the tick of the row before them (None: the first)."""
    ticks = np.asarray(ticks, dtype=float)
    r = np.zeros((len(ticks), WIDTH))
    before = np.concatenate(([ticks[0] - 1 if after is None else after], ticks[:-1]))
    r[:, SLICES["skipped"]] = (ticks - before - 1)[:, None]
    r[:, SLICES["t"]] = (ticks / RATE)[:, None]
    r[:, SLICES["mono"]] = (mono0 + ticks / RATE)[:, None]
    r[:, SLICES["fresh"]] = 1.0 if fresh is None else np.asarray(fresh, dtype=float)[:, None]
    r[:, SLICES["lateness"]] = 0.0 if lateness is None else np.asarray(lateness, dtype=float)[:, None]
    r[:, SLICES["e1"]] = e1
    # a torque is held over its deadlines on time; `hold` says otherwise
    r[:, SLICES["hold"]] = (ticks - before)[:, None] if hold is None else np.asarray(hold, dtype=float)[:, None]
    return r


def test_gaps_in_the_ticks_are_missed_periods_across_batches():
    m = LoopMonitor(RATE, 1000)
    m.feed(rows_for([0, 1, 2, 5]))  # 3 and 4 skipped
    m.feed(rows_for([8, 9], after=5))  # 6 and 7 skipped, at the batch boundary
    assert m.missed == 4 and m.ticks == 6


@given(st.lists(st.integers(min_value=1, max_value=5), min_size=1, max_size=60), st.integers(1, 7))
def test_missed_is_the_skipped_periods_however_the_rows_are_batched(steps, batch):
    ticks = np.cumsum([0] + steps)
    m = LoopMonitor(RATE, int(ticks[-1]) + 1)
    for i in range(0, len(ticks), batch):
        m.feed(rows_for(ticks[i:i + batch], after=None if i == 0 else int(ticks[i - 1])))
    assert m.missed == sum(s - 1 for s in steps)
    assert m.ticks == len(ticks)


def test_rate_is_ticks_over_the_recent_wall_time():
    m = LoopMonitor(RATE, 10_000)
    assert m.rate is None
    every_other = np.arange(0, 2000, 2)  # a 500 Hz schedule that runs every second period
    for i in range(0, len(every_other), 50):
        m.feed(rows_for(every_other[i:i + 50], after=None if i == 0 else int(every_other[i - 1])))
    assert m.rate == pytest.approx(250.0, rel=0.03)
    assert "250" in m.progress_line() or "249" in m.progress_line()


def test_progress_line_shows_time_rate_error_and_missed():
    m = LoopMonitor(RATE, 1001)
    m.feed(rows_for(np.arange(0, 100), e1=0.0123))
    m.feed(rows_for(np.arange(102, 200), after=99, e1=0.0123))
    line = m.progress_line()
    assert line.startswith("\r") and "t   0.40 s" in line and "tick    199/1000" in line
    assert "Hz" in line and "12.30 mrad" in line and "missed 2" in line


def test_warnings_are_throttled_and_count_what_happened_since_the_last():
    m = LoopMonitor(RATE, 10_000, warn_every_s=5.0)
    m.feed(rows_for(np.arange(0, 10)))
    assert m.warning(now=0.0) is None  # nothing to say

    m.feed(rows_for([12, 13], after=9, lateness=[0.0031, 0.0002]))
    first = m.warning(now=1.0)
    assert first is not None and "2 deadline(s) missed" in first and "3.1 ms" in first and "500 Hz" in first
    assert "up to 2 in a row" in first
    assert first.startswith("mobets: warning: t = 0.00 to 0.03 s")

    m.feed(rows_for([20, 21], after=13, fresh=[0, 1]))  # 6 more missed, one read held
    assert m.warning(now=3.0) is None  # within 5 s of the first
    m.feed(rows_for([22, 23], after=21))
    later = m.warning(now=6.5)
    assert later is not None and "6 deadline(s) missed" in later and "1 read(s) failed" in later
    assert "up to 6 in a row" in later
    assert "t = 0.03 to 0.05 s" in later
    assert m.warning(now=20.0) is None  # all said: nothing new since
    assert m.missed == 8 and m.held == 1


def test_a_torque_held_long_without_a_missed_deadline_is_warned_of_as_a_stall_inside_a_tick():
    """A host stalled between a tick's read and its write holds the torque before past its
    period and skips nothing: the count of missed deadlines cannot see it; the holds can.
    A long hold across skipped deadlines is told once, as those deadlines."""
    m = LoopMonitor(RATE, 10_000)
    m.feed(rows_for(np.arange(0, 6), hold=[np.nan, 1.0, 1.49, 1.62, 0.4, 1.0]))  # one past 1.5
    first = m.warning(now=0.0)
    assert first is not None and "1 torque(s) held past 1.5 periods without a missed deadline" in first
    assert "deadline(s) missed" not in first and m.missed == 0
    m.feed(rows_for([9, 10], after=5))  # three skipped: their torque's 4-period hold is theirs to tell
    later = m.warning(now=10.0)
    assert later is not None and "3 deadline(s) missed" in later and "torque(s) held" not in later
