"""Timing samples of the loop: written into preallocated arrays on the hot path,
summarised (p50, p99, max) only afterwards."""

from __future__ import annotations

import numpy as np

SECTIONS = ("read", "compute", "write", "publish")


class LoopStats:
    def __init__(self, capacity: int):
        self.capacity = capacity
        self.lateness = np.zeros(capacity)
        self.sections = np.zeros((capacity, len(SECTIONS)))
        self.n = 0

    def record(self, lateness: float, read: float, compute: float, write: float, publish: float) -> None:
        k = self.n
        if k < self.capacity:
            self.lateness[k] = lateness
            row = self.sections[k]
            row[0], row[1], row[2], row[3] = read, compute, write, publish
            self.n = k + 1

    @staticmethod
    def _summary_us(x: np.ndarray) -> dict:
        if len(x) == 0:
            return {"p50": None, "p99": None, "max": None}
        return {"p50": float(np.percentile(x, 50) * 1e6), "p99": float(np.percentile(x, 99) * 1e6),
                "max": float(x.max() * 1e6)}

    def summary(self) -> dict:
        return {
            "lateness_us": self._summary_us(self.lateness[: self.n]),
            "sections_us": {name: self._summary_us(self.sections[: self.n, i]) for i, name in enumerate(SECTIONS)},
        }
