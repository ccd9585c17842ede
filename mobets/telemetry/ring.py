"""A single-producer, single-consumer ring of float64 rows in shared memory.

The control loop pushes one row per tick; another process pops what has arrived. The
producer never waits: when the consumer has fallen a full ring behind, the row is dropped
and counted. Each side writes only its own index, after the data it covers, and 8-byte
aligned stores are atomic on the machines we run on (x86-64, aarch64 with numpy's
aligned buffers), so no lock is needed; a consumer may see a row one pop late, never torn.
"""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np

_HEADER = 4  # write index, read index, dropped, width


class TelemetryRing:
    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, width: int, owner: bool):
        self.shm, self.capacity, self.width, self._owner = shm, capacity, width, owner
        self._header = np.ndarray((_HEADER,), dtype=np.uint64, buffer=shm.buf)
        self._data = np.ndarray((capacity, width), dtype=np.float64, buffer=shm.buf, offset=_HEADER * 8)

    @classmethod
    def create(cls, capacity: int, width: int) -> TelemetryRing:
        shm = shared_memory.SharedMemory(create=True, size=(_HEADER + capacity * width) * 8)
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
        self._data[w % self.capacity] = row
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
        idx = (r + np.arange(n)) % self.capacity
        rows = self._data[idx].copy()
        h[1] = r + n
        return rows

    def close(self) -> None:
        # Views into the buffer must go before it can close.
        del self._header, self._data
        self.shm.close()
        if self._owner:
            self.shm.unlink()
