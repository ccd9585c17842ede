"""What the robot's sensors report: the true state quantized to their resolution.

Arm (MX-64): 4096 counts per revolution, velocity in 0.229 rpm units. Wheels (E4P on the
motor shaft): 400 counts per motor revolution times the gear ratio; the board counts the
velocity over a window, so one count per window is its resolution. Rounding to the
nearest count keeps the error zero-mean; a real encoder's zero is arbitrary anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobets.core.config import MobetsConfig


@dataclass(frozen=True)
class SensorModel:
    position_quantum: np.ndarray  # rad per count, per joint
    velocity_quantum: np.ndarray  # rad/s per unit, per joint

    @classmethod
    def from_config(cls, cfg: MobetsConfig) -> SensorModel:
        arm, wheel = cfg.actuators.arm, cfg.actuators.wheel
        wheel_count = 2 * math.pi / wheel.counts_per_wheel_rev
        arm_count = 2 * math.pi / arm.counts_per_rev
        arm_velocity = arm.velocity_unit_rpm * 2 * math.pi / 60
        return cls(
            np.array([wheel_count, wheel_count, arm_count, arm_count, arm_count]),
            np.array([wheel_count / wheel.velocity_window_s] * 2 + [arm_velocity] * 3),
        )

    def measure(self, theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # rint is np.round at 0 decimals (half to even), without its Python wrappers: this
        # runs every tick of a simulation
        return (
            np.rint(theta / self.position_quantum) * self.position_quantum,
            np.rint(theta_dot / self.velocity_quantum) * self.velocity_quantum,
        )
