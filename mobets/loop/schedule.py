"""Absolute deadlines t0 + k T: sleep until just before each one, then spin.

A deadline is never re-anchored to when a tick happened to run (lerobot's CycleTimer
does, and so drifts). When a tick runs so late that whole periods have passed, those
periods are skipped and counted as missed, as ros2_control's controller manager does,
rather than run back to back to catch up.

The clock and the sleep are injected so that a test can drive the schedule exactly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable


@dataclass(frozen=True)
class LoopClock:
    """The loop's time: the wall clock's, or a test's virtual one (a host that stalls on
    cue, with a plant that moves meanwhile: tests/virtual_host.py)."""

    monotonic: Callable[[], float] = time.monotonic  # deadlines, reads, sample ages
    perf_counter: Callable[[], float] = time.perf_counter  # the sections' timings
    sleep: Callable[[float], None] = time.sleep


WALL_CLOCK = LoopClock()


@dataclass
class Schedule:
    period_s: float
    spin_s: float = 0.0002  # sleep until this long before the deadline, then spin
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    start: float | None = None
    tick: int = 0  # index of the deadline waited for next
    missed: int = 0  # periods skipped because a tick overran them
    _t0: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        if self.period_s <= 0:
            raise ValueError("period_s must be > 0")
        self._t0 = self.clock() if self.start is None else self.start

    @property
    def t0(self) -> float:
        return self._t0

    def deadline(self, k: int | None = None) -> float:
        return self._t0 + (self.tick if k is None else k) * self.period_s

    def wait(self) -> float:
        """Wait for the next deadline; return the lateness of the wake-up (s, >= 0).

        If the deadline has passed by more than a period, jump to the latest deadline not
        after now, count the periods in between as missed, and run at once."""
        now = self.clock()
        target = self.deadline()
        if now - target >= self.period_s:
            behind = int((now - target) // self.period_s)
            self.missed += behind
            self.tick += behind
            target = self.deadline()
        else:
            remaining = target - now - self.spin_s
            if remaining > 0:
                self.sleep(remaining)
            while self.clock() < target:
                pass
        lateness = max(0.0, self.clock() - target)
        self.tick += 1
        return lateness
