"""What Mx64Arm hands out: its lifecycle state, what it learnt of each servo, one read.

Frozen records, so a state read in one cycle cannot be changed by the next.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class Lifecycle(Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"  # configured, talking, torque off
    ACTIVE = "active"  # torque on, commands accepted
    FINALIZED = "finalized"  # closed


@dataclass(frozen=True)
class ServoInfo:
    servo_id: int
    joint: int
    model_number: int
    firmware_version: int
    register_limit: int  # P2 Current Limit(38), 3.36 mA; P1 Torque Limit(34), 0.1 %
    goal_limit: int  # the largest |setpoint| write() sends, in Goal Current/Torque units


@dataclass(frozen=True)
class ArmState:
    """One read: joint quantities in rad, rad/s and N m; NaN for the servos in `failed`."""

    positions_rad: tuple[float, ...]
    velocities_rad_s: tuple[float, ...]
    torques_nm: tuple[float, ...]
    failed: tuple[int, ...]  # servo IDs that gave no usable reply within the retries
    stamp_s: float  # time.monotonic() when the replies were in

    @property
    def ok(self) -> bool:
        return not self.failed
