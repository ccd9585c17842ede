"""The per-tick record of a run, its column layout, and its CSV file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

JOINTS = ("R", "L", "1", "2", "3")
POSE = ("X", "Y", "Z", "phi")
PLATFORM = ("x", "y", "phi")
LOOP = ("lateness_s", "fresh", "skipped", "hold")

# name -> per-element suffixes; every run writes these columns in this order.
FIELDS: dict[str, tuple[str, ...]] = {
    "theta": JOINTS,          # true joint angles (measured ones on a real robot)
    "theta_meas": JOINTS,     # what the sensors reported
    "theta_d": JOINTS,
    "e1": JOINTS,             # measured position error the controller saw (eq. 13)
    "e2": JOINTS,             # measured velocity error
    "s": JOINTS,              # sliding variable (eq. 16)
    "tau": JOINTS,            # torque sent, N m
    "x3_hat": JOINTS,         # ESO's estimate of f (NaN without an ESO)
    "f": JOINTS,              # true total disturbance of eq. (11) (NaN where unknown)
    "P_e": POSE,              # end-effector pose [X, Y, Z, phi]
    "P_d": POSE,
    "pose": PLATFORM,         # platform x_v, y_v, phi_v
    "pose_d": PLATFORM,
    "loop": LOOP,             # the loop's tick: wake-up lateness (s), fresh read (1) or held (0),
                              # periods skipped just before it (missed deadlines), how long the
                              # torque before its own was in force (periods); NaN in simulate
}
# Each field's unit, per element (theta's wheels and joints are all angles).
_ANGLES, _RATES = ("rad",) * 5, ("rad/s",) * 5
UNITS: dict[str, tuple[str, ...]] = {
    "theta": _ANGLES, "theta_meas": _ANGLES, "theta_d": _ANGLES, "e1": _ANGLES, "e2": _RATES, "s": _RATES,
    "tau": ("N m",) * 5, "x3_hat": ("rad/s^2",) * 5, "f": ("rad/s^2",) * 5,  # f: an acceleration (eq. 11)
    "P_e": ("m", "m", "m", "rad"), "P_d": ("m", "m", "m", "rad"),
    "pose": ("m", "m", "rad"), "pose_d": ("m", "m", "rad"),
    "loop": ("s", "1 = fresh", "periods", "periods"),
}
UNITS_PREFIX = "# units: "  # the file's first line; numpy's loadtxt/genfromtxt and pandas (comment="#") skip it
assert all(len(UNITS[k]) == len(v) for k, v in FIELDS.items()), "a unit per column"
# Columns that runs written before them lack; read back as NaN ("not known").
ADDED_LATER = frozenset({"loop_skipped", "loop_hold"})


@dataclass
class Timeseries:
    """Preallocated columns, filled one row per tick."""

    t: np.ndarray
    columns: dict[str, np.ndarray]
    rows: int = 0

    @classmethod
    def allocate(cls, n: int) -> Timeseries:
        return cls(np.full(n, np.nan), {k: np.full((n, len(v)), np.nan) for k, v in FIELDS.items()})

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name][: self.rows]

    @property
    def time(self) -> np.ndarray:
        return self.t[: self.rows]

    def header(self) -> list[str]:
        return ["t"] + [f"{k}_{s}" for k, v in FIELDS.items() for s in v]

    @staticmethod
    def units() -> list[str]:
        """Each column's unit, in header() order."""
        return ["s"] + [u for k in FIELDS for u in UNITS[k]]

    def write_csv(self, path: Path) -> None:
        data = np.column_stack([self.time] + [self[k] for k in FIELDS])
        header = UNITS_PREFIX + ",".join(self.units()) + "\n" + ",".join(self.header())
        np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.9g")


def read_csv(path: Path) -> Timeseries:
    """A timeseries file back as columns (for reports and tests)."""
    with Path(path).open() as f:
        line = f.readline()
        skip = 1
        while line.startswith("#"):  # the units line (and any other comment) before the header
            line, skip = f.readline(), skip + 1
        header = line.strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=skip, ndmin=2)
    index = {name: i for i, name in enumerate(header)}
    ts = Timeseries(data[:, index["t"]].copy(), {}, rows=len(data))
    for k, v in FIELDS.items():
        ts.columns[k] = np.column_stack([
            data[:, index[name]] if name in index or name not in ADDED_LATER else np.full(len(data), np.nan)
            for name in (f"{k}_{s}" for s in v)])
    return ts
