"""Why an emulated servo refuses an instruction, which hardware faults it reports, and
the status packet's error byte each protocol makes of them.

Errors stay protocol-neutral (`InstructionFault`) in the device; `status_error` is where
Protocol 2.0's error number (and its Alert bit) and Protocol 1.0's error bits are made.
"""

from __future__ import annotations

from enum import Enum, IntFlag


class InstructionFault(Enum):
    """Why a device refused an instruction: the status packet's error, before the protocol
    encodes it (P2's error number, P1's error bits)."""

    RESULT_FAIL = "result fail"
    INSTRUCTION = "instruction"
    CRC = "crc"
    RANGE = "data range"
    LENGTH = "data length"
    LIMIT = "data limit"
    ANGLE_LIMIT = "angle limit"
    ACCESS = "access"


class HardwareError(IntFlag):
    """Hardware Error Status(70) bits. P1's error bits for the same three conditions
    (voltage, overheating, overload) sit at the same positions."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


P1_HARDWARE_BITS = HardwareError.INPUT_VOLTAGE | HardwareError.OVERHEATING | HardwareError.OVERLOAD
P2_ALERT = 0x80
_F = InstructionFault  # the tables' shorthand
_P2_ERROR = {None: 0, _F.RESULT_FAIL: 1, _F.INSTRUCTION: 2, _F.CRC: 3, _F.RANGE: 4, _F.LENGTH: 5, _F.LIMIT: 6,
             _F.ANGLE_LIMIT: 6, _F.ACCESS: 7}
# P1 has no access/length/limit errors of its own: "out of the range for use" is the Range bit.
_P1_ERROR = {None: 0, _F.RESULT_FAIL: 0x08, _F.INSTRUCTION: 0x40, _F.CRC: 0x10, _F.RANGE: 0x08, _F.LENGTH: 0x08,
             _F.LIMIT: 0x08, _F.ANGLE_LIMIT: 0x02, _F.ACCESS: 0x08}


def status_error(protocol: int, fault: InstructionFault | None, hardware_error: int) -> int:
    """The ERR byte of a status packet reporting fault (None: success), on a device whose
    Hardware Error Status (P1: its error conditions) is hardware_error."""
    if protocol == 2:
        return _P2_ERROR[fault] | (P2_ALERT if hardware_error else 0)
    return _P1_ERROR[fault] | (hardware_error & P1_HARDWARE_BITS)
