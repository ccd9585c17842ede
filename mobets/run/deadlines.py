"""The host's own verdict on a real-time run: how many of its deadlines it kept.

A tick that runs whole periods late skips them (loop/schedule.py): the torque of the tick
before stays in force over two periods or more, and the observer and the law step the time
that passed. A run that skipped many has tracked the host's stalls, not the controller, and
says "completed" only in the sense that its reference ran out. Past
`loop.max_missed_fraction` of its deadlines it ends as "overrun" (exit 8), its files
written as any run's: the emulator's verdict on its own lag (exit 5) has a twin on the host.
Lock-step has no deadlines, and a run that ended otherwise keeps its own outcome.

The budget is over the whole run; the worst second of it is told beside (worst_window):
a run that skipped 4.7 % of its deadlines, a fifth of them in its last second, lost the
path there and is within the budget.
"""

from __future__ import annotations

import numpy as np


def missed_fraction(result: dict) -> float:
    """The share of the run's deadlines it skipped: those missed over those run or missed."""
    missed, ticks = result.get("missed", 0), result.get("ticks", 0)
    return missed / (missed + ticks) if missed + ticks else 0.0


def judge_deadlines(result: dict, max_missed_fraction: float, lockstep: bool) -> dict:
    """The loop's result as it stands, or, for a completed real-time run past the budget,
    ended as "overrun" with the one line that says so."""
    if lockstep or result["exit"] != "completed":
        return result
    share = missed_fraction(result)
    if share <= max_missed_fraction:
        return result
    reason = (f"the host missed {result['missed']} of {result['missed'] + result['ticks']} deadlines "
              f"({100 * share:.1f} %; loop.max_missed_fraction = {100 * max_missed_fraction:g} %): the run tracked "
              "the host's stalls, not the controller; give the loop a quieter host or a lower --rate")
    return {**result, "exit": "overrun", "exit_reason": reason}


WINDOW_S = 1.0  # the stretch the worst of a run is told over


def worst_window(t: np.ndarray, skipped: np.ndarray, period_s: float, window_s: float = WINDOW_S) -> dict | None:
    """The stretch of window_s, from a deadline, that skipped the most deadlines, as
    {"from_s", "missed", "deadlines"}: a run under the budget overall can have lost a
    second of its path to the host all the same. The skipped deadlines are put back on the
    grid: a tick's `skipped` are the periods just before it. None without ticks."""
    if len(t) == 0:
        return None
    counts = np.nan_to_num(skipped).astype(int)
    back = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)  # 0, 1, .. per tick
    missed_at = np.sort(np.repeat(t, counts) - period_s * (back + 1))
    starts = np.union1d(t, missed_at)
    missed = np.searchsorted(missed_at, starts + window_s - 1e-9 * period_s) - np.searchsorted(missed_at, starts)
    i = int(np.argmax(missed))
    ran = np.searchsorted(t, starts[i] + window_s - 1e-9 * period_s) - np.searchsorted(t, starts[i])
    return {"from_s": float(starts[i]), "missed": int(missed[i]), "deadlines": int(ran + missed[i])}
