"""The host's own verdict on a real-time run: how many of its deadlines it kept.

A tick that runs whole periods late skips them (loop/schedule.py): the torque of the tick
before stays in force over two periods or more, and the observer and the law step the time
that passed. A run that skipped many has tracked the host's stalls, not the controller, and
says "completed" only in the sense that its reference ran out. Past
`loop.max_missed_fraction` of its deadlines it ends as "overrun" (exit 8), its files
written as any run's: the emulator's verdict on its own lag (exit 5) has a twin on the host.
Lock-step has no deadlines, and a run that ended otherwise keeps its own outcome.

A budget over the whole run hides a burst: a run that skipped 4.7 % of its deadlines, a
fifth of them in its last second, lost the path there. So the worst second of it
(worst_window) has a budget of its own, `loop.max_missed_fraction_second`: on the virtual
host, stalls that skipped a tenth of a second's deadlines, three periods at a time or
more, took the end effector 7 to 17 mm off the path within it (one or two at a time they cost
little: the count is the host's health, and the lock-step twin, run/lockstep_twin.py,
says what the tracking was worth).
"""

from __future__ import annotations

import numpy as np

from mobets.core.config import LoopConfig
from mobets.loop.hold import LONG_HOLD


REMEDY = "give the loop a quieter host or a lower --rate"  # a run the machine's timing voided


def missed_fraction(result: dict) -> float:
    """The share of the run's deadlines it skipped: those missed over those run or missed."""
    missed, ticks = result.get("missed", 0), result.get("ticks", 0)
    return missed / (missed + ticks) if missed + ticks else 0.0


def judge_deadlines(result: dict, loop: LoopConfig, lockstep: bool, worst_second: dict | None = None) -> dict:
    """The loop's result as it stands, or, for a completed real-time run past either budget
    (the whole run's, its worst second's: worst_window's figure), ended as "overrun" with
    the one line that says so."""
    if lockstep or result["exit"] != "completed":
        return result
    share = missed_fraction(result)
    if share > loop.max_missed_fraction:
        missed = result["missed"]
        where = (f"{missed} of {missed + result['ticks']} deadlines ({100 * share:.1f} %; "
                 f"loop.max_missed_fraction = {100 * loop.max_missed_fraction:g} %): the run tracked")
    elif worst_second and (burst := _share(worst_second)) > loop.max_missed_fraction_second:
        where = (f"{worst_second['missed']} of {worst_second['deadlines']} deadlines in the second from "
                 f"t = {worst_second['from_s']:.1f} s ({100 * burst:.1f} %; loop.max_missed_fraction_second = "
                 f"{100 * loop.max_missed_fraction_second:g} %): the run tracked there")
    else:
        return result
    reason = f"the host missed {where} the host's stalls, not the controller; {REMEDY}"
    return {**result, "exit": "overrun", "exit_reason": reason}


def _share(window: dict) -> float:
    return window["missed"] / window["deadlines"] if window["deadlines"] else 0.0


def hold_summary(t: np.ndarray, held: np.ndarray) -> dict | None:
    """How long the run's torques were in force, in periods (the rows' `hold`): p50, p99 and
    max, how many were held past LONG_HOLD, and the tick that ended the longest. None
    without a measured hold (lock-step's are its deadlines, simulate's unknown)."""
    known = np.isfinite(held)
    if not known.any():
        return None
    h = held[known]
    longest = int(np.argmax(h))
    return {"p50": float(np.percentile(h, 50)), "p99": float(np.percentile(h, 99)), "max": float(h[longest]),
            "long": int((h > LONG_HOLD).sum()), "long_over": LONG_HOLD, "longest_ended_at_s": float(t[known][longest])}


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
