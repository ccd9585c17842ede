"""When a board latched its state, on the host's clock, from the microseconds it reports.

The host stamps a SYNC just before its write; the board latches when the frame reaches
it, after the USB adapter (or, emulated, a thread that had to wake) passed it on: 0.1 to
1.1 ms later on this machine, and never the same twice. At a wheel's 12 rad/s each 0.3 ms
of that spread is 4 mrad the law took for an error (measured: the wheels' e1 2.0-2.5 mrad
RMS in real time against 0.4 in lock-step, their torque chattering three times as much).

So each DRIVE frame carries the board's own microsecond clock at the latch, modulo 2^16
(docs/wheel-protocol.md). The two clocks differ by an unknown offset and drift by some
ppm. Each cycle gives d = board time - host stamp = offset + delay, with delay >= 0: the
least d over the last WINDOW_S is the offset to within the least delay (NTP's minimum
filter), and a latch's host time is its board time less that. What is left is the least
delay itself (the host's time runs ahead by it, the same every cycle) and the drift
over the window (50 us at 25 ppm).

The 16-bit count wraps every 65.536 ms; it is unwrapped with the host's time between two
latches, so that a gap of any length (a stalled host, a board silent for a while) is
taken whole. A board that restarts (its heartbeat's uptime goes back) gets a new
BoardClock, as every configure() does.
"""

from __future__ import annotations

from collections import deque

WRAP_US = 1 << 16


class BoardClock:
    WINDOW_S = 2.0  # of the minimum filter: long against the delays' spread, short against drift

    def __init__(self) -> None:
        self._raw: int | None = None  # the last latched_us
        self._board_us = 0  # unwrapped, since the first
        self._stamped_at = 0.0  # the host's stamp of the last
        self._window: deque[tuple[float, float]] = deque()  # (host stamp, d), d increasing

    def latch_time(self, latched_us: int, stamped_at: float) -> float:
        """The host time of a latch the board stamped `latched_us`, for a SYNC the host
        stamped `stamped_at` (just before its write, on the host's clock)."""
        if self._raw is None:
            self._board_us = latched_us
        else:
            step = (latched_us - self._raw) % WRAP_US
            elapsed_us = (stamped_at - self._stamped_at) * 1e6
            self._board_us += step + WRAP_US * round((elapsed_us - step) / WRAP_US)
        self._raw, self._stamped_at = latched_us, stamped_at
        board_s = self._board_us * 1e-6
        d = board_s - stamped_at
        window = self._window
        while window and window[-1][1] >= d:
            window.pop()
        window.append((stamped_at, d))
        while window[0][0] < stamped_at - self.WINDOW_S:
            window.popleft()
        return board_s - window[0][1]
