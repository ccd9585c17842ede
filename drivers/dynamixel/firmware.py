"""The two MX-64 firmwares as one strategy each, chosen once by `firmware_for(protocol)`.

`Mx64Arm` runs one lifecycle and one cycle; what differs between the MX-64(2.0) firmware
(Protocol 2.0, model 311) and the stock MX-64T (Protocol 1.0, model 310) is here: which
registers hold the state and the setpoint, their units, and the few set-up and recovery
steps one firmware has and the other lacks (docs/protocol-facts.md).
"""

from __future__ import annotations

import abc
from collections.abc import Callable

from mobets.drivers.dynamixel import units
from mobets.drivers.dynamixel.settings import ServoActuator
from mobets.drivers.dynamixel.tables import (
    MODEL_NUMBER,
    P1_HARDWARE_BITS,
    P2_OPERATING_MODE_CURRENT,
    ControlTable,
    HardwareError,
    table_for,
)
from mobets.drivers.dynamixel.transactions import Transactions
from mobets.drivers.dynamixel.units import Joint

Setting = Callable[[int, str, int], None]  # (servo, register, value): an EEPROM write, checked


class Firmware(abc.ABC):
    """What one firmware's servos need; the base holds what the two share."""

    protocol: int
    watchdog_step_s: float | None = None  # the servo's own bus watchdog, if it has one
    goal: str  # the current setpoint's register
    limit: str  # the register that caps it
    current_unit_a: float  # amps per unit of `goal`
    state_names: tuple[str, str, str]  # (effort, velocity, position): one contiguous block
    eeprom_fix: str  # what to do when a servo refuses an EEPROM setting

    def __init__(self) -> None:
        self.table: ControlTable = table_for(self.protocol)
        self.model_number: int = MODEL_NUMBER[self.protocol]
        self.block: tuple[int, int] = self.table.span(self.state_names)  # (start, length)
        self.effort, self.velocity, self.position = (self.table[n] for n in self.state_names)

    @abc.abstractmethod
    def velocity_unit_rpm(self, actuator: ServoActuator) -> float:
        ...

    def set_mode(self, setting: Setting, sid: int) -> None:
        """configure: the servo's control mode, where it is an EEPROM setting."""

    def usable_limit(self, tx: Transactions, sid: int, limit: int) -> int:
        """configure: the setpoint's cap as found, after any repair a past fault needs."""
        return limit

    def goal_cap(self, limit: int) -> int:
        """The largest goal in register units the encoding can carry under `limit`."""
        return limit

    def arm_watchdog(self, tx: Transactions, sid: int, units: int) -> bool:
        """configure: the servo's own watchdog, `units` of its step (0: off). Returns
        whether it had tripped since the last session (and is now cleared)."""
        return False  # a firmware without one: nothing to set

    def enable_torque_mode(self, tx: Transactions, sid: int) -> None:
        """activate: what must be set, besides the goal, before Torque Enable."""

    def torque_mode_on(self, tx: Transactions, sid: int) -> bool:
        """activate: whether the servo follows its current setpoint once enabled."""
        return True

    @abc.abstractmethod
    def hardware_error(self, tx: Transactions, sid: int) -> HardwareError:
        ...

    @abc.abstractmethod
    def reboot(self, tx: Transactions, sid: int, wait_for: Callable[[int], None]) -> None:
        """Clear a shutdown; the servo is left torque-off with a zero goal."""

    @abc.abstractmethod
    def joint_values(self, counts: int, speed: int, effort: int, joint: Joint, actuator: ServoActuator
                     ) -> tuple[float, float, float]:
        """(angle rad, velocity rad/s, torque N m) from the block's raw values."""


class P2Firmware(Firmware):
    """MX-64(2.0): Present Current/Velocity/Position at 126 (10 bytes), Goal Current(102)."""

    protocol = 2
    watchdog_step_s = 0.020  # Bus Watchdog(98), 1..127 steps
    goal, limit = "Goal Current", "Current Limit"
    current_unit_a = units.P2_CURRENT_UNIT_A
    state_names = ("Present Current", "Present Velocity", "Present Position")
    eeprom_fix = "torque must be off"

    def velocity_unit_rpm(self, actuator: ServoActuator) -> float:
        return actuator.velocity_unit_rpm  # the configured unit is Present Velocity's

    def set_mode(self, setting: Setting, sid: int) -> None:
        setting(sid, "Operating Mode", P2_OPERATING_MODE_CURRENT)  # EEPROM: needs torque off

    def hardware_error(self, tx: Transactions, sid: int) -> HardwareError:
        return HardwareError(tx.read(sid, "Hardware Error Status", "hardware_errors", allow_alert=True))

    def arm_watchdog(self, tx: Transactions, sid: int, units: int) -> bool:
        """Bus Watchdog(98): -1 means it tripped (the Goal values are read-only until it is
        written 0); 1..127 steps of 20 ms arm it."""
        current = tripped = tx.read(sid, "Bus Watchdog", "configure")
        if tripped == -1:
            tx.write(sid, "Bus Watchdog", 0, "configure")  # clears the error
            current = 0
        if current != units:
            tx.write(sid, "Bus Watchdog", units, "configure")
        return tripped == -1

    def reboot(self, tx: Transactions, sid: int, wait_for: Callable[[int], None]) -> None:
        tx.reboot(sid)  # its status may carry the Alert being cleared
        wait_for(sid)

    def joint_values(self, counts: int, speed: int, effort: int, joint: Joint, actuator: ServoActuator
                     ) -> tuple[float, float, float]:
        return (units.counts_to_rad(counts, joint),
                units.velocity_to_rad_s(speed, joint, self.velocity_unit_rpm(actuator)),
                units.units_to_joint_nm(effort, joint, actuator.torque_constant_nm_per_a, self.current_unit_a))


class P1Firmware(Firmware):
    """Stock MX-64T: Present Position/Speed/Load at 36 (6 bytes), Goal Torque(71). The table
    has no current beside the position, so the torque comes from Present Load, an estimate
    in 0.1 % of full scale, taken as the configured stall torque."""

    protocol = 1
    goal, limit = "Goal Torque", "Torque Limit"
    current_unit_a = units.P1_CURRENT_UNIT_A
    state_names = ("Present Load", "Present Speed", "Present Position")
    eeprom_fix = "power-cycle to clear Lock(47), then retry"

    def velocity_unit_rpm(self, actuator: ServoActuator) -> float:
        return units.P1_VELOCITY_UNIT_RPM  # Present Speed has its own unit

    def usable_limit(self, tx: Transactions, sid: int, limit: int) -> int:
        if limit == 0:
            # What a past shutdown leaves (its condition is gone: the status had no bits).
            limit = tx.read(sid, "Max Torque", "configure")
            tx.write(sid, "Torque Limit", limit, "configure")
        return limit

    def goal_cap(self, limit: int) -> int:
        return min(limit, units.SIGN_MAGNITUDE_MAX)

    def enable_torque_mode(self, tx: Transactions, sid: int) -> None:
        tx.write(sid, "Torque Ctrl Mode Enable", 1, "activate")  # RAM: set here, not at configure

    def torque_mode_on(self, tx: Transactions, sid: int) -> bool:
        return tx.read(sid, "Torque Ctrl Mode Enable", "activate") == 1

    def hardware_error(self, tx: Transactions, sid: int) -> HardwareError:
        _, error = tx.read_status(sid, "Present Temperature", "hardware_errors")
        return HardwareError(error & P1_HARDWARE_BITS)

    def reboot(self, tx: Transactions, sid: int, wait_for: Callable[[int], None]) -> None:
        """No Reboot instruction: restore what the shutdown left (torque off, zero goal);
        the Torque Limit it zeroed is restored by configure (usable_limit)."""
        _, error = tx.read_status(sid, "Present Temperature", "reboot")
        tx.check("reboot", sid, error)  # the condition is still there
        tx.write(sid, "Torque Enable", 0, "reboot")
        tx.write(sid, self.goal, 0, "reboot")

    def joint_values(self, counts: int, speed: int, effort: int, joint: Joint, actuator: ServoActuator
                     ) -> tuple[float, float, float]:
        return (units.counts_to_rad(counts, joint, wrap=True),  # counts within one turn
                units.velocity_to_rad_s(speed, joint, self.velocity_unit_rpm(actuator)),
                units.load_to_joint_nm(effort, joint, actuator.torque_limit_nm))


FIRMWARES: dict[int, type[Firmware]] = {1: P1Firmware, 2: P2Firmware}


def firmware_for(protocol: int) -> Firmware:
    try:
        return FIRMWARES[protocol]()
    except KeyError:
        raise ValueError(f"protocol must be 1 or 2, not {protocol!r}") from None
