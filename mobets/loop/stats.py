"""Timing samples of the loop: written into preallocated arrays on the hot path,
summarised (p50, p99, max) only afterwards.

Besides the sections, each fresh tick records how old its samples were when its torque
started to act (the arm's and the wheels'), on the loop's clock: the delays a real-time
run really had, in the form lock-step can play back (`--lockstep --latency-ms`)."""

from __future__ import annotations

import numpy as np

SECTIONS = ("read", "compute", "write", "publish")


class LoopStats:
    def __init__(self, capacity: int):
        self.capacity = capacity
        self.lateness = np.zeros(capacity)
        self.sections = np.zeros((capacity, len(SECTIONS)))
        self.n = 0
        self.ages = np.zeros((capacity, 2))  # sample to torque, s: the arm's, the wheels'
        self.fresh = 0

    def record(self, lateness: float, read: float, compute: float, write: float, publish: float) -> None:
        k = self.n
        if k < self.capacity:
            self.lateness[k] = lateness
            row = self.sections[k]
            row[0], row[1], row[2], row[3] = read, compute, write, publish
            self.n = k + 1

    def record_ages(self, arm_s: float, wheels_s: float) -> None:
        """A fresh tick: how old its arm and wheel samples were when its torque acted."""
        k = self.fresh
        if k < self.capacity:
            self.ages[k, 0], self.ages[k, 1] = arm_s, wheels_s
            self.fresh = k + 1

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
            "sample_to_torque_us": {name: self._summary_us(self.ages[: self.fresh, i])
                                    for i, name in enumerate(("arm", "wheels"))},
            "delays_ms": self.delays_ms(),
        }

    def delays_ms(self) -> dict | None:
        """The run's typical delays as lock-step's READ, WRITE, WHEELS (the medians): the
        servos' state taken as the tick starts and acting WRITE later, the boards' WHEELS
        before the servos'. Same sample-to-torque intervals, so lock-step replays them."""
        if self.fresh == 0:
            return None
        arm, wheels = np.median(self.ages[: self.fresh], axis=0) * 1e3
        return {"read": 0.0, "write": float(max(arm, 0.0)), "wheels": float(max(wheels - max(arm, 0.0), 0.0))}
