"""The MX-64 as an actuator: what torque its registers produce, and what its sensors say.

Current mode only (P2 Operating Mode 0; P1 Torque Ctrl Mode Enable 1), which is how mobets
drives the arm; in any other mode the emulated servo applies no torque, since its
position and velocity loops are not modelled.

- Current: Goal Current (3.36 mA units, P2) or Goal Torque (4.5 mA units, P1), bounded by
  the Current Limit register (P2), the Torque Limit register (P1, 0.1 % of the stall
  current) and the configured current limit.
- Torque: torque constant x current, at the output shaft (the constant in the
  configuration is stall torque over stall current, so it includes the 200:1 gear).
- Voltage: the motor's back EMF leaves no torque at the no-load speed: in the direction of
  motion the available torque falls linearly from stall at rest to zero at the limit.
- Sensors: the shaft's position in counts (4096 per revolution) around the mount's zero,
  velocity in 0.229 rpm (P2) or 0.114 rpm (P1) units, current in the register's units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mobets.firmware_mock.dynamixel import Mx64, OperatingMode

from mobets.core.config import ArmActuatorConfig

P2_CURRENT_A = 3.36e-3
P1_CURRENT_A = 4.5e-3
RPM = 2 * math.pi / 60
VELOCITY_UNIT_RAD_S = {2: 0.229 * RPM, 1: 0.114 * RPM}


@dataclass(frozen=True)
class Mount:
    """How a joint angle maps onto the servo's counts (the lab's assembly)."""

    zero_count: int = 2048
    direction: int = 1


class Mx64Actuator:
    def __init__(self, device: Mx64, config: ArmActuatorConfig, mount: Mount):
        self.device, self.config, self.mount = device, config, mount
        self._count_rad = 2 * math.pi / config.counts_per_rev
        self._stall_nm = config.torque_limit_nm  # the configuration computes it on every access
        # (settings_version, powered, current): the robot asks for the torque after every
        # packet, and reading the registers it follows from costs more than the packet.
        self._drive: tuple[int, bool, float] | None = None

    @property
    def powered(self) -> bool:
        """Whether the motor may produce torque (the device's torque_enabled)."""
        return self._commanded()[1]

    def current_a(self) -> float:
        """The current the servo drives now, at the motor, in the servo's own direction."""
        return self._commanded()[2]

    def _commanded(self) -> tuple[int, bool, float]:
        version = self.device.settings_version
        if self._drive is None or self._drive[0] != version:
            self._drive = (version, self.device.torque_enabled, self._registers_current_a())
        return self._drive

    def _registers_current_a(self) -> float:
        d = self.device
        if not d.torque_enabled or d.operating_mode != OperatingMode.CURRENT:
            return 0.0
        limit = self.config.current_limit_a
        if d.protocol == 2:
            amps = d.goal_current_raw * P2_CURRENT_A
            limit = min(limit, d.torque_limit_raw * P2_CURRENT_A)
        else:
            raw = d.goal_torque_raw
            amps = 0.0 if raw is None else raw * P1_CURRENT_A
            limit = min(limit, d.torque_limit_raw / 1000.0 * self.config.current_limit_a)
        return max(-limit, min(limit, amps))

    def joint_torque(self, joint_velocity: float) -> float:
        """Torque on the joint, after the torque-speed (voltage) limit."""
        tau = self.config.torque_constant_nm_per_a * self.current_a() * self.mount.direction
        stall = self._stall_nm
        headroom = max(0.0, 1.0 - abs(joint_velocity) / self.config.velocity_limit_rad_s)
        if tau * joint_velocity > 0:  # driving with the motion: back EMF eats the voltage
            tau = math.copysign(min(abs(tau), stall * headroom), tau)
        return tau

    def sense(self, angle: float, velocity: float, torque: float) -> None:
        """Write what the servo's sensors report into its registers."""
        d, m = self.device, self.mount
        counts = m.zero_count + m.direction * round(angle / self._count_rad)
        vel_units = round(m.direction * velocity / VELOCITY_UNIT_RAD_S[d.protocol])
        amps = m.direction * torque / self.config.torque_constant_nm_per_a
        unit = P2_CURRENT_A if d.protocol == 2 else P1_CURRENT_A
        load = None
        if d.protocol == 1:
            load = round(1000.0 * m.direction * torque / self._stall_nm)
        d.set_present(counts, vel_units, round(amps / unit), d.supply_dv, 35, load_units=load)
