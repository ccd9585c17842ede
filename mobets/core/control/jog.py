"""The jog's law: one joint along a minimum-jerk profile, the others held where they were,
by computed torque on the nominal model (gravity and inertia), with integral action so
that friction and the model's errors leave no steady offset. Pure functions of arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def min_jerk(t: float, duration: float, start: float, end: float) -> tuple[float, float, float]:
    """Position, velocity and acceleration at t of the quintic from start to end (rest to rest)."""
    if duration <= 0.0 or t >= duration:
        return end, 0.0, 0.0
    s = max(t, 0.0) / duration
    d = end - start
    return (start + d * (10 * s**3 - 15 * s**4 + 6 * s**5),
            d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
            d * (60 * s - 180 * s**2 + 120 * s**3) / duration**2)


def profile_duration(distance: float, speed: float) -> float:
    """The quintic's peak speed is 1.875 distance / duration: this keeps it at `speed`."""
    return max(0.5, 1.875 * abs(distance) / speed)


@dataclass(frozen=True)
class JogGains:
    bandwidth_hz: float = 6.0  # the closed loop's natural frequency, critically damped (100 Hz cycles, ~5 ms of delay)

    @property
    def kp(self) -> float:
        return (2 * math.pi * self.bandwidth_hz) ** 2

    @property
    def kd(self) -> float:
        return 2 * 2 * math.pi * self.bandwidth_hz

    @property
    def ki(self) -> float:
        return (2 * math.pi * self.bandwidth_hz) ** 3 / 8  # slow enough to stay well damped


def jog_torque(mass: np.ndarray, gravity: np.ndarray, error: np.ndarray, error_rate: np.ndarray,
               accel_d: np.ndarray, integral: np.ndarray, gains: JogGains, limit: np.ndarray) -> np.ndarray:
    """tau = G + M (qdd_d + kd e' + kp e + ki int e), clipped to the jog's limit."""
    command = accel_d + gains.kd * error_rate + gains.kp * error + gains.ki * integral
    return np.clip(gravity + mass @ command, -limit, limit)
