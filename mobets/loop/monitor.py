"""The run as a person at the terminal follows it: a progress line, and throttled warnings
about missed deadlines and held reads.

It reads the telemetry rows in the parent process, so the loop itself never formats or
prints anything: each row says how many periods were skipped before it, how long the
torque before its own was in force, and whether its read was fresh or the last good
state was held.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from mobets.loop.hold import LONG_HOLD
from mobets.loop.rows import SLICES

RATE_WINDOW_S = 1.0  # the progress line's rate: ticks over about the last second
WARN_EVERY_S = 5.0  # at most one warning line per this long


class LoopMonitor:
    def __init__(self, rate_hz: float, total_ticks: int, warn_every_s: float = WARN_EVERY_S):
        self.rate_hz, self.total_ticks, self.warn_every_s = rate_hz, total_ticks, warn_every_s
        self.ticks = 0
        self.missed = 0
        self.held = 0
        self.t = 0.0
        self.e1_max = 0.0  # the latest tick's largest joint error, rad
        self._recent: deque[tuple[float, int]] = deque()  # (monotonic, ticks so far)
        self._pending_missed = 0  # since the last warning
        self._pending_held = 0
        self._pending_long = 0  # torques held past LONG_HOLD periods by ticks that skipped nothing
        self._pending_late = 0.0
        self._pending_longest = 0  # the most periods skipped in a row
        self._next_warning = -np.inf
        self._window_from: float | None = None  # the tick time the next warning counts from

    def feed(self, rows: np.ndarray) -> None:
        if not len(rows):
            return
        if self._window_from is None:
            self._window_from = float(rows[0, SLICES["t"]][0])
        per_tick = rows[:, SLICES["skipped"]]
        skipped = int(per_tick.sum())
        self._pending_longest = max(self._pending_longest, int(per_tick.max()))
        held = int((rows[:, SLICES["fresh"]][:, 0] == 0).sum())
        self.ticks += len(rows)
        self.missed += skipped
        self.held += held
        self._pending_missed += skipped
        self._pending_held += held
        # a skipped deadline is told as one already; a long hold without one is a stall inside a tick
        in_time = rows[:, SLICES["skipped"]][:, 0] == 0
        self._pending_long += int((rows[in_time, SLICES["hold"]][:, 0] > LONG_HOLD).sum())
        self._pending_late = max(self._pending_late, float(rows[:, SLICES["lateness"]].max()))
        self.t = float(rows[-1, SLICES["t"]][0])
        self.e1_max = float(np.abs(rows[-1, SLICES["e1"]]).max())
        mono = float(rows[-1, SLICES["mono"]][0])
        self._recent.append((mono, self.ticks))
        while len(self._recent) > 2 and mono - self._recent[1][0] >= RATE_WINDOW_S:
            self._recent.popleft()

    @property
    def rate(self) -> float | None:
        """Ticks per second over about the last RATE_WINDOW_S, None before two batches."""
        if len(self._recent) < 2:
            return None
        (m0, n0), (m1, n1) = self._recent[0], self._recent[-1]
        return (n1 - n0) / (m1 - m0) if m1 > m0 else None

    def progress_line(self) -> str:
        rate = self.rate
        shown = f"{rate:6.1f} Hz" if rate is not None else "    -- Hz"
        return (f"\r  t {self.t:6.2f} s  tick {round(self.t * self.rate_hz):6d}/{self.total_ticks - 1}  {shown}  "
                f"|e1| max {1e3 * self.e1_max:7.2f} mrad  missed {self.missed}   ")

    def warning(self, now: float) -> str | None:
        """One line when deadlines were missed or reads held since the last one, at most
        every warn_every_s of `now` (a monotonic time)."""
        if not (self._pending_missed or self._pending_held or self._pending_long) or now < self._next_warning:
            return None
        parts = []
        if self._pending_missed:
            parts.append(f"{self._pending_missed} deadline(s) missed (up to {self._pending_longest} in a row; "
                         f"worst wake-up lateness {1e3 * self._pending_late:.1f} ms): this machine does not "
                         f"keep up with {self.rate_hz:g} Hz; try a lower --rate")
        if self._pending_long:
            parts.append(f"{self._pending_long} torque(s) held past {LONG_HOLD:g} periods without a missed deadline "
                         f"(the host stalled inside a tick, or woke late)")
        if self._pending_held:
            parts.append(f"{self._pending_held} read(s) failed and the last good state was held")
        line = (f"mobets: warning: t = {self._window_from:.2f} to {self.t:.2f} s: " + "; ".join(parts))
        self._pending_missed = self._pending_held = self._pending_longest = self._pending_long = 0
        self._pending_late = 0.0
        self._next_warning = now + self.warn_every_s
        self._window_from = self.t
        return line
