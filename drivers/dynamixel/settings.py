"""What Mx64Arm needs to know of its bus and its servos: read-only attributes, by name.

The driver takes any object that has them (structural typing), so it stands without the
application's configuration schema: mobets passes its validated config sections
(`DynamixelBusConfig`, `ArmActuatorConfig`), a script may pass its own frozen dataclass.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol


class ServoBus(Protocol):
    """The arm's servo bus and how each servo sits on its joint, in joint order."""

    @property
    def protocol(self) -> int: ...  # 1 or 2
    @property
    def ids(self) -> Sequence[int]: ...
    @property
    def zero_counts(self) -> Sequence[int]: ...  # the raw position at joint angle 0
    @property
    def directions(self) -> Sequence[int]: ...  # +1 or -1: the servo's sense against the joint's


class ServoActuator(Protocol):
    """The servo as a motor (MX-64: 4096 counts per turn, 0.229 rpm per velocity unit)."""

    @property
    def torque_constant_nm_per_a(self) -> float: ...
    @property
    def current_limit_a(self) -> float: ...
    @property
    def torque_limit_nm(self) -> float: ...
    @property
    def counts_per_rev(self) -> int: ...
    @property
    def velocity_unit_rpm(self) -> float: ...
