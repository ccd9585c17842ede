"""CPU time of the stack's processes over a window, from /proc (Linux; None elsewhere).

A real-time run on two cores shares them between the loop, the emulator's device side,
its physics and the parent with Rerun; each one's share of a core over the run says
where the time went.
"""

from __future__ import annotations

import os
import time

_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity; every CPU where that is not known)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def cpu_seconds(pid: int) -> float | None:
    """User plus system time of process `pid` (all its threads), or None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat[stat.rindex(b")") + 2:].split()  # the name may hold spaces; it ends at ")"
    return (int(fields[11]) + int(fields[12])) / _TICKS  # utime, stime: fields 14 and 15 of stat


class CpuWindow:
    """start() and stop() around a stretch of wall time; percent() of one core per process."""

    def __init__(self, pids: dict[str, int | None]):
        self.pids = {name: pid for name, pid in pids.items() if pid is not None}
        self._start: dict[str, float | None] = {}
        self._stop: dict[str, float | None] = {}
        self._wall = (0.0, 0.0)

    def start(self) -> None:
        self._start = {name: cpu_seconds(pid) for name, pid in self.pids.items()}
        self._wall = (time.monotonic(), 0.0)

    def stop(self) -> None:
        if not self._start:
            return
        self._stop = {name: cpu_seconds(pid) for name, pid in self.pids.items()}
        self._wall = (self._wall[0], time.monotonic())

    def percent(self) -> dict[str, float | None]:
        wall = self._wall[1] - self._wall[0]
        out: dict[str, float | None] = {}
        for name in self.pids:
            a, b = self._start.get(name), self._stop.get(name)
            out[name] = None if a is None or b is None or wall <= 0 else round(100.0 * (b - a) / wall, 1)
        return out
