"""The emulated robot's clock against the wall clock: its lag, measured and shared.

A real robot never falls behind real time; an emulated one does when its physics process
waits for a core. The lag of a frame is the wall time at which the frame's state was
published minus the robot time it holds, both counted from the origin the physics
started on: lag = (now - origin) - t. A frame is computed once its end has passed, so
the lag is at least the wake-up latency plus the frame's cost; a starved process makes it
grow by the whole stall.

The physics publishes its lag in a `ClockBlock`, a named block of shared memory that the
host side of a run (`mobets run`) attaches to by name, watches while the loop runs, and
reads the final figures from. Each slot has one writer; 8-byte aligned stores are atomic
on the machines we run on, so no lock is needed.

What the host sees of the robot is what its devices sample, so that is what the verdict
is on: the age of the state a device answered with, behind the wall time at which the
request reached it (a `SampleMeter` per bus, in the process that serves it). A physics
that fell behind between two samples (the whole VM stalled, then the physics, at
SCHED_FIFO, caught up in a fraction of a millisecond) showed the host nothing stale; a
device that samples while the physics is behind waits for it (realtime.py), and only what
it could not wait out counts.
"""

from __future__ import annotations

import math
import time
from multiprocessing import resource_tracker, shared_memory

import numpy as np

REALTIME_FRAME_S = 0.001  # the physics' frame in real time: the devices sample between frames
# A device samples when a request reaches it: the latest frame's state moved on at its
# rate over the time since. Never further than two frames: later than that, the physics
# itself is behind, which its lag watch reports.
MAX_SAMPLE_EXTRAPOLATION_S = 2 * REALTIME_FRAME_S

# slots of the block (float64); the writer of each is in brackets
ORIGIN = 0  # [physics] time.monotonic() of robot time 0
ROBOT_TIME = 1  # [physics] robot time of the latest frame, s
LAG = 2  # [physics] the latest frame's lag, s
PEAK = 3  # [physics] the largest lag since the watch began (0 before)
FRAMES = 4  # [physics] at stop: frames watched
WATCHED_FROM = 5  # [physics] robot time at which it saw the watch begin, NaN before
P50, P99, MAX, BEFORE_MAX = 6, 7, 8, 9  # [physics] at stop: lag over the watch; the largest before it
CPU_S = 10  # [physics] at stop: its CPU time over the watch, s
FINAL = 11  # [physics] 1 once the figures at stop are in
WATCH = 12  # [host] 1 when control starts (the lag counts from the next frame), 2 when it ends
PID = 13  # [physics] its process id
# [the bus's serving process] while the host controls: the oldest state a device answered
# with (s behind the request), and how many samples integrated ahead of a late physics
SAMPLE_AGE = {"servos": 14, "wheels": 15}
SAMPLES_CAUGHT_UP = {"servos": 16, "wheels": 17}
SLOTS = 18


class LagHistogram:
    """Lags in log-spaced bins from 1 µs to 100 s (2 % wide), and the exact maximum:
    percentiles to within a bin in constant memory, however long the run."""

    LOW_S, DECADES, PER_DECADE = 1e-6, 8, 120

    def __init__(self) -> None:
        self.counts = np.zeros(self.DECADES * self.PER_DECADE + 2, dtype=np.int64)  # + under, over
        self.max = 0.0
        self.n = 0

    def add(self, lag_s: float) -> None:
        if lag_s <= self.LOW_S:
            k = 0
        else:
            k = min(len(self.counts) - 1, 1 + int(math.log10(lag_s / self.LOW_S) * self.PER_DECADE))
        self.counts[k] += 1
        self.n += 1
        if lag_s > self.max:
            self.max = lag_s

    def percentile(self, q: float) -> float:
        """The upper edge of the bin holding the q-th percentile (an upper bound), s."""
        if self.n == 0:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q / 100.0 * self.n)))
        upper = self.LOW_S * 10.0 ** (k / self.PER_DECADE)
        return min(upper, self.max)


class ClockBlock:
    """The shared slots; `create` (the emulator), `attach` by name (the host), `close`."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool):
        self.shm, self._owner = shm, owner
        self.slots = np.ndarray((SLOTS,), dtype=np.float64, buffer=shm.buf)

    @classmethod
    def create(cls) -> ClockBlock:
        block = cls(shared_memory.SharedMemory(create=True, size=SLOTS * 8), owner=True)
        block.slots[:] = 0.0
        block.slots[WATCHED_FROM] = math.nan
        return block

    @classmethod
    def attach(cls, name: str, foreign: bool = True) -> ClockBlock:
        """foreign: this process is not the creator's child (it has a resource tracker
        of its own)."""
        shm = shared_memory.SharedMemory(name=name)
        if foreign:
            # Python < 3.13 registers an attached block with this process's resource
            # tracker, which would unlink it (and warn of a leak) when this process exits:
            # it is the emulator's to unlink, not ours.
            resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001 - no public way before 3.13
        return cls(shm, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    def __getitem__(self, slot: int) -> float:
        return float(self.slots[slot])

    def __setitem__(self, slot: int, value: float) -> None:
        self.slots[slot] = value

    def figures(self) -> dict | None:
        """The lag over the watched part of the run, in ms, once the physics has stopped."""
        if not self.slots[FINAL]:
            return None
        ms = lambda slot: 1e3 * float(self.slots[slot])  # noqa: E731
        frames = int(self.slots[FRAMES])
        return {"p50": ms(P50), "p99": ms(P99), "max": ms(MAX), "frames": frames,
                "before_control_max": ms(BEFORE_MAX), "physics_cpu_s": float(self.slots[CPU_S]),
                "watched_from_s": float(self.slots[WATCHED_FROM]), "origin_mono": float(self.slots[ORIGIN]),
                **self.sample_figures()}

    def sample_age_max(self) -> float:
        """The oldest state any device answered with while the host controlled, s."""
        return max(float(self.slots[slot]) for slot in SAMPLE_AGE.values())

    def sample_figures(self) -> dict:
        return {"sample_age_max": 1e3 * self.sample_age_max(),
                "samples_caught_up": int(sum(self.slots[slot] for slot in SAMPLES_CAUGHT_UP.values()))}

    def close(self) -> None:
        del self.slots  # views into the buffer go before it can close
        self.shm.close()
        if self._owner:
            self.shm.unlink()


class LagMeter:
    """The physics' side: one `frame(now, t)` per published frame."""

    def __init__(self, block: ClockBlock | None, origin: float):
        self.block, self.origin = block, origin
        self.histogram = LagHistogram()
        self.before_max = 0.0
        self.watching = False
        self._cpu_at_watch = 0.0
        self._cpu_watched: float | None = None
        if block is not None:
            block[ORIGIN] = origin

    def frame(self, now: float, t: float) -> float:
        lag = (now - self.origin) - t
        if self.block is None:
            return lag
        slots = self.block.slots  # the array itself: this runs once per frame
        watch = slots[WATCH]
        if self.watching and watch == 1.0:
            h = self.histogram
            h.add(lag)
            if lag >= h.max:
                slots[PEAK] = lag
        elif self.watching:  # the host's watch is over: the rest of the run does not count
            self.watching = False
            self._cpu_watched = time.process_time() - self._cpu_at_watch
        elif watch == 1.0:
            self.watching = True
            slots[WATCHED_FROM] = t
            self._cpu_at_watch = time.process_time()
            self.histogram.add(lag)
            slots[PEAK] = lag
        elif watch == 0.0 and lag > self.before_max:
            self.before_max = lag
        slots[LAG], slots[ROBOT_TIME] = lag, t
        return lag

    def finish(self) -> None:
        b = self.block
        if b is None:
            return
        h = self.histogram
        b[P50], b[P99], b[MAX] = h.percentile(50), h.percentile(99), h.max
        b[BEFORE_MAX], b[FRAMES] = self.before_max, h.n
        if self._cpu_watched is None:
            self._cpu_watched = time.process_time() - self._cpu_at_watch if self.watching else 0.0
        b[CPU_S] = self._cpu_watched
        b[FINAL] = 1.0


class SampleMeter:
    """A bus's side: one `note(age, caught_up)` per sample its devices take (caught_up: it
    integrated ahead of a late physics), counted while the host controls (the block's WATCH
    slot is 1)."""

    def __init__(self, block: ClockBlock, bus: str):
        self.block = block
        self.age_slot, self.caught_up_slot = SAMPLE_AGE[bus], SAMPLES_CAUGHT_UP[bus]

    def note(self, age_s: float, caught_up: bool) -> None:
        slots = getattr(self.block, "slots", None)  # gone once the block is closed (the run is over)
        if slots is None or slots[WATCH] != 1.0:
            return
        if age_s > slots[self.age_slot]:
            slots[self.age_slot] = age_s
        if caught_up:
            slots[self.caught_up_slot] += 1.0
