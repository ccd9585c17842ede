"""The layout of one telemetry row: what the loop publishes each tick."""

from __future__ import annotations

import numpy as np

# name -> width; the order is the row's
FIELDS: dict[str, int] = {
    "t": 1,            # the tick's nominal time k T, s
    "mono": 1,         # the tick's time on time.monotonic(): its deadline in real time (what the reference
                       # is for), when the read returned in lock-step; aligns with the emulator's truth
    "lateness": 1,     # wake-up past the deadline, s
    "fresh": 1,        # 1 if this tick's read succeeded, 0 if the last good state was held
    "skipped": 1,      # periods skipped just before this tick: its missed deadlines
    "hold": 1,         # how long the torque before this tick's was in force, in periods: from its
                       # write to this one's (real time, the loop's clock; lock-step: skipped + 1)
    "theta_meas": 5,
    "theta_dot_meas": 5,
    "theta_d": 5,
    "e1": 5,
    "e2": 5,
    "s": 5,
    "tau": 5,
    "x3_hat": 5,
    "pose_odom": 3,    # the platform's pose from wheel odometry
    "pose_d": 3,
    "P_d": 4,
}
WIDTH = sum(FIELDS.values())
SLICES: dict[str, slice] = {}
_at = 0
for _name, _w in FIELDS.items():
    SLICES[_name] = slice(_at, _at + _w)
    _at += _w


def columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    return {name: rows[:, s] for name, s in SLICES.items()}


def loop_health(c: dict[str, np.ndarray]) -> np.ndarray:
    """The timeseries' `loop` column (mobets/timeseries.py LOOP) from columns(rows)."""
    return np.column_stack([c["lateness"][:, 0], c["fresh"][:, 0], c["skipped"][:, 0], c["hold"][:, 0]])
