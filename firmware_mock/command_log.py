"""The devices' commands to the physics, each stamped with when it was given, in shared memory.

The physics process integrates frames on a grid of the monotonic clock (physics_process.py).
A frame it wakes up late for (its process preempted: on this VM 5-19 ms a few times a run)
is caught up later, and caught up with "the command as it stands" it applied the torques
the devices gave during the stall to the whole of it: a torque up to 19 ms early, which the
devices, integrating ahead of the late physics on their own twin with the torques as they
were, had not played. Their next samples then jumped to the physics' other robot. So each
command is kept with its time, and a frame takes the one in force at its own end on the
wall clock: on time that is the latest (as before, within a frame's lateness), and late it
is what the robot would have had then.

One writer, any readers, no lock: the writer fills the slot of entry n, then publishes
n + 1 as the count (an aligned 8-byte store, in order on x86, as the state block's seqlock
relies on too). A reader walks back from the newest entry and checks, after copying, that
the writer has not come round to that slot meanwhile.
"""

from __future__ import annotations

import time

import numpy as np

# Entries kept: the devices command about 1.5 kHz a bus in real time (a torque for each new
# frame, and for each new setpoint), so 512 are ~0.3 s, far more than a physics late by the
# devices' MAX_CATCH_UP_S (20 ms) can need; one older than all of them has its oldest.
DEPTH = 512
# A reader gives up an entry whose slot the writer may be refilling: this many entries short
# of the ring's length.
GUARD = 8


class CommandLog:
    """`write(values)` stamps them with the monotonic clock; `read(out)` the latest, and
    `read_at(t, out)` the one in force at t."""

    def __init__(self, ctx, size: int, depth: int = DEPTH):
        self.size, self.depth = size, depth
        self.raw = ctx.RawArray("d", 1 + depth * (size + 1))  # [count | (stamp, values) x depth]
        self._view: np.ndarray | None = None

    def __getstate__(self):  # the view is per process
        return {"size": self.size, "depth": self.depth, "raw": self.raw, "_view": None}

    @property
    def _entries(self) -> np.ndarray:
        if self._view is None:
            self._view = np.frombuffer(self.raw, dtype=np.float64)
        return self._view

    def _slot(self, i: int) -> int:
        return 1 + (i % self.depth) * (self.size + 1)

    def write(self, values: np.ndarray, stamp: float | None = None) -> None:
        v = self._entries
        n = int(v[0])
        s = self._slot(n)
        v[s] = time.monotonic() if stamp is None else stamp
        v[s + 1:s + 1 + self.size] = values
        v[0] = n + 1  # published once whole

    def written(self) -> bool:
        return self._entries[0] > 0.0

    def read(self, out: np.ndarray) -> bool:
        """The latest command into `out`; False if none was written."""
        return self.read_at(np.inf, out)

    def read_at(self, t: float, out: np.ndarray) -> bool:
        """The command in force at monotonic time t (the latest stamped at or before it)
        into `out`; the oldest kept if all are later. False if none was written."""
        v, size = self._entries, self.size
        while True:
            n = int(v[0])
            if n == 0:
                return False
            oldest = max(0, n - (self.depth - GUARD))
            i = n - 1
            while i > oldest and v[self._slot(i)] > t:
                i -= 1
            s = self._slot(i)
            out[:] = v[s + 1:s + 1 + size]
            if int(v[0]) - i <= self.depth - GUARD:  # its slot was not refilled while read
                return True
