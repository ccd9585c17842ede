"""The emulator's ground truth, written to a side channel (a CSV file), never the protocol."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TextIO

import numpy as np

JOINTS = ("R", "L", "1", "2", "3")
HEADER = ",".join(["t", "mono"] + [f"{k}_{j}" for k in ("theta", "theta_dot") for j in JOINTS]
                  + ["pose_x", "pose_y", "pose_phi"] + [f"{k}_{j}" for k in ("tau", "f") for j in JOINTS])

WIDTH = len(HEADER.split(","))
ROW_FORMAT = ",".join(["%.9g"] * WIDTH) + "\n"  # what f"{v:.9g}" gives, in one operation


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

    def __call__(self, t: float, y: np.ndarray, tau: np.ndarray, f: np.ndarray) -> None:
        """A row for robot time t, y = [theta, theta_dot, pose]; `mono` (time.monotonic(),
        system-wide) lets a host on the same machine align the row with its own ticks."""
        values = np.concatenate(([t, time.monotonic()], y, tau, f))
        self._f.write(ROW_FORMAT % tuple(values.tolist()))
        self.rows += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


class RawTruth:
    """Real time: TruthFile's rows as raw float64, for `append_raw_rows` to turn into CSV
    afterwards. ~1 µs a row instead of ~30 µs of formatting in the physics' frame."""

    def __init__(self, csv_path: str | Path):
        self.path = raw_path(csv_path)
        self._f = self.path.open("wb", buffering=1 << 16)
        self._row = np.empty(WIDTH)
        self.rows = 0

    def __call__(self, t: float, y: np.ndarray, tau: np.ndarray, f: np.ndarray) -> None:
        """A row for robot time t: y = [theta, theta_dot, pose] is the row's order already."""
        r = self._row
        r[0], r[1], r[2:15], r[15:20], r[20:25] = t, time.monotonic(), y, tau, f
        self._f.write(r.tobytes())
        self.rows += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def raw_path(csv_path: str | Path) -> Path:
    return Path(str(csv_path) + ".rows")


def append_raw_rows(csv_path: str | Path) -> int:
    """Append the raw rows a RawTruth left beside `csv_path` to it as CSV; remove them.
    Whole rows only: a writer killed mid-row leaves a part that is dropped."""
    raw = raw_path(csv_path)
    if not raw.exists():
        return 0
    data = np.fromfile(raw, dtype=np.float64)
    data = data[:len(data) // WIDTH * WIDTH].reshape(-1, WIDTH)
    with Path(csv_path).open("a") as f:
        np.savetxt(f, data, fmt="%.9g", delimiter=",")
    raw.unlink()
    return len(data)


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    names = HEADER.split(",")
    return {n: data[:, i] for i, n in enumerate(names)}
