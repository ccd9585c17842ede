"""The ways the servo bus can fail, as types a caller can catch (python-can's tree).

    DynamixelError
      CommunicationError   no reply, a corrupt reply, the port busy, a write that failed
      DeviceError          a servo answered with an error in its status byte
      ConfigurationError   wrong model or firmware, a missing ID, a setting refused
      LifecycleError       a call the arm's lifecycle state does not allow
      ServoErrors          several servos failed one operation; .errors holds each

Each str() is one line: the operation, the servo ID and its joint, the cause, and the
fix where there is one. Servos are named "servo 2 (joint 2)"; joints count from 1 as in
configs/mobets.toml.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from mobets.drivers.dynamixel.tables import (
    HARDWARE_ERROR_TEXT,
    P1_HARDWARE_BITS,
    P2_ALERT,
    P2_ERROR_NUMBER_MASK,
    P2_ERROR_NUMBERS,
    HardwareError,
    hardware_names,
    p1_error_names,
)


def servo_label(servo_id: int, joint: int | None) -> str:
    return f"servo {servo_id}" + (f" (joint {joint})" if joint is not None else "")


class DynamixelError(Exception):
    def __init__(self, message: str, *, servo_id: int | None = None, joint: int | None = None):
        super().__init__(message)
        self.servo_id = servo_id
        self.joint = joint


class CommunicationError(DynamixelError):
    """A transaction that got no usable reply. `result` is the SDK's COMM_* code and
    `result_text` what packetHandler.getTxRxResult says about it."""

    def __init__(self, message: str, *, servo_id: int | None = None, joint: int | None = None,
                 operation: str = "", result: int | None = None, result_text: str = "", attempts: int = 1):
        super().__init__(message, servo_id=servo_id, joint=joint)
        self.operation = operation
        self.result = result
        self.result_text = result_text
        self.attempts = attempts


class ConfigurationError(DynamixelError):
    pass


class LifecycleError(DynamixelError, RuntimeError):
    pass


@dataclass(frozen=True)
class ServoFault:
    """One servo's status error, decoded.

    protocol 2: `error_number` is ERR bits 0-6 (0: none), `alert` bit 7, and `hardware`
    the Hardware Error Status read after an Alert (None if that read failed).
    protocol 1: `error_bits` is the status byte, and `hardware` its hardware subset.
    """

    servo_id: int
    joint: int | None
    protocol: int
    error_byte: int
    hardware: HardwareError | None

    @classmethod
    def from_status(cls, protocol: int, servo_id: int, joint: int | None, error_byte: int,
                    hardware_status: int | None = None) -> ServoFault:
        if protocol == 2:
            hw = HardwareError(hardware_status) if hardware_status is not None else None
        else:
            hw = HardwareError(error_byte & P1_HARDWARE_BITS)
        return cls(servo_id, joint, protocol, error_byte, hw)

    @property
    def alert(self) -> bool:
        return self.protocol == 2 and bool(self.error_byte & P2_ALERT)

    @property
    def error_number(self) -> int:
        return self.error_byte & P2_ERROR_NUMBER_MASK if self.protocol == 2 else 0

    @property
    def error_bits(self) -> int:
        return self.error_byte if self.protocol == 1 else 0

    def describe(self) -> str:
        parts = []
        if self.protocol == 2:
            if self.error_number:
                name, meaning = P2_ERROR_NUMBERS.get(self.error_number, ("error", "an unknown error number"))
                parts.append(f"{name} ({self.error_number}): {meaning}")
            if self.alert:
                parts.append(self._hardware_text("Alert"))
        else:
            others = p1_error_names(self.error_byte & ~P1_HARDWARE_BITS)
            if self.hardware:
                parts.append(self._hardware_text("error"))
            parts += others
        return f"{servo_label(self.servo_id, self.joint)}: " + "; ".join(parts or ["no error"])

    def _hardware_text(self, prefix: str) -> str:
        if self.hardware is None:
            return f"hardware {prefix} (Hardware Error Status could not be read)"
        names = hardware_names(self.hardware) or ["no condition reported"]
        fixes = [HARDWARE_ERROR_TEXT[f][1] for f in HardwareError if self.hardware & f]
        shutdown = (f"torque is off until reboot({self.servo_id})" if self.protocol == 2
                    else "Torque Limit drops to 0 while it lasts")
        return f"hardware {prefix}: {', '.join(names)} ({shutdown}); fix: {'; '.join(fixes)}"


class DeviceError(DynamixelError):
    """One or more servos reported an error; `faults` holds each, lowest ID first."""

    def __init__(self, operation: str, faults: tuple[ServoFault, ...] | list[ServoFault]):
        faults = tuple(sorted(faults, key=lambda f: f.servo_id))
        if not faults:
            raise ValueError("DeviceError needs at least one fault")
        super().__init__(f"{operation}: " + " | ".join(f.describe() for f in faults),
                         servo_id=faults[0].servo_id, joint=faults[0].joint)
        self.operation = operation
        self.faults = faults

    @property
    def hardware(self) -> HardwareError:
        """Every hardware condition any of the faults reported."""
        bits = HardwareError(0)
        for f in self.faults:
            bits |= f.hardware or 0
        return bits


class ServoErrors(DynamixelError):
    """An operation that went on past failing servos and reports them all at the end."""

    def __init__(self, operation: str, errors: Mapping[int, DynamixelError], note: str = ""):
        self.operation = operation
        self.errors = dict(sorted(errors.items()))
        lines = "; ".join(f"[{e}]" for e in self.errors.values())
        super().__init__(f"{operation} failed on servo(s) {', '.join(map(str, self.errors))}: {lines}"
                         + (f"; {note}" if note else ""))


def raise_collected(operation: str, errors: Mapping[int, DynamixelError]) -> None:
    """Raise one error for what several servos reported: its own when only one failed."""
    if len(errors) == 1:
        raise next(iter(errors.values()))
    if errors:
        raise ServoErrors(operation, errors)
