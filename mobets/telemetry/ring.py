"""A single-producer, single-consumer ring of float64 rows in shared memory.

The control loop pushes one row per tick; another process pops what has arrived. The
producer never waits: when the consumer has fallen a full ring behind, the row is dropped
and counted. Each side writes only its own index. Stores to different addresses may
become visible out of order on a weakly ordered machine (aarch64: a Raspberry Pi, a
Jetson), so a reader could see the new write index before the row it covers: each slot
therefore carries its row's sequence number (its write index + 1), stored after the row,
and the consumer takes a slot only when that number reads the one it expects before and
after it copied the row. A row not yet whole is taken at the next pop, never torn.
"""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np

_HEADER = 4  # write index, read index, dropped, width
_SEQ = 1  # each slot: the row's sequence number, then the row


class TelemetryRing:
    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, width: int, owner: bool):
        self.shm, self.capacity, self.width, self._owner = shm, capacity, width, owner
        self._header = np.ndarray((_HEADER,), dtype=np.uint64, buffer=shm.buf)
        self._slots = np.ndarray((capacity, _SEQ + width), dtype=np.float64, buffer=shm.buf, offset=_HEADER * 8)
        self._seq, self._data = self._slots[:, 0], self._slots[:, _SEQ:]

    @classmethod
    def create(cls, capacity: int, width: int) -> TelemetryRing:
        shm = shared_memory.SharedMemory(create=True, size=(_HEADER + capacity * (_SEQ + width)) * 8)
        ring = cls(shm, capacity, width, owner=True)
        ring._header[:] = (0, 0, 0, width)
        return ring

    @classmethod
    def attach(cls, name: str, capacity: int, width: int) -> TelemetryRing:
        return cls(shared_memory.SharedMemory(name=name), capacity, width, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    @property
    def dropped(self) -> int:
        return int(self._header[2])

    # -- producer: the loop --------------------------------------------------------------
    def push(self, row: np.ndarray) -> bool:
        h = self._header
        w = int(h[0])
        if w - int(h[1]) >= self.capacity:
            h[2] += 1
            return False
        slot = w % self.capacity
        self._data[slot] = row
        self._seq[slot] = w + 1  # after the row: the slot is whole once this reads w + 1
        h[0] = w + 1
        return True

    # -- consumer ------------------------------------------------------------------------
    def pop(self, limit: int | None = None) -> np.ndarray:
        """The rows that have arrived, oldest first (a copy), and free their slots."""
        h = self._header
        r, w = int(h[1]), int(h[0])
        n = w - r if limit is None else min(w - r, limit)
        if n <= 0:
            return np.empty((0, self.width))
        expected = r + 1 + np.arange(n)
        idx = (expected - 1) % self.capacity
        before = self._seq[idx].copy()
        rows = self._data[idx].copy()
        whole = (before == expected) & (self._seq[idx] == expected)
        n = int(np.argmin(whole)) if not whole.all() else n  # up to the first slot not yet whole
        h[1] = r + n
        return rows[:n]

    def close(self) -> None:
        # Views into the buffer must go before it can close.
        del self._header, self._data, self._seq, self._slots
        self.shm.close()
        if self._owner:
            self.shm.unlink()
