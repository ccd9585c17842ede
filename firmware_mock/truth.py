"""The emulator's ground truth, written to a side channel (a CSV file), never the protocol."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TextIO

import numpy as np

JOINTS = ("R", "L", "1", "2", "3")
HEADER = ",".join(["t", "mono"] + [f"{k}_{j}" for k in ("theta", "theta_dot") for j in JOINTS]
                  + ["pose_x", "pose_y", "pose_phi"] + [f"{k}_{j}" for k in ("tau", "f") for j in JOINTS])


class TruthFile:
    """One row per physics step, and one for the start; buffered, and flushed on close.

    A row holds the state at its time t, and tau and f over the step that ended there."""

    def __init__(self, path: str | Path, append: bool = False):
        """append: go on with a file another writer started (and closed), header and all."""
        self.path = Path(path)
        self._f: TextIO = self.path.open("a" if append else "w", buffering=1 << 16)
        if not append:
            self._f.write(HEADER + "\n")
        self.rows = 0

    def __call__(self, t: float, theta: np.ndarray, theta_dot: np.ndarray, pose: np.ndarray,
                 tau: np.ndarray, f: np.ndarray) -> None:
        """A row for robot time t; `mono` (time.monotonic(), system-wide) lets a host on the
        same machine align the row with its own ticks."""
        values = np.concatenate(([t, time.monotonic()], theta, theta_dot, pose, tau, f))
        self._f.write(",".join(f"{v:.9g}" for v in values) + "\n")
        self.rows += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    names = HEADER.split(",")
    return {n: data[:, i] for i, n in enumerate(names)}
