"""What can go wrong between the host and the wheel boards, as types a caller can catch.

Codec errors (a frame that is not ours, or not well formed) live with the codec in
frames.py; these are about the boards themselves.
"""

from __future__ import annotations

from collections.abc import Mapping

from mobets.drivers.wheels.frames import Fault


class WheelBusError(Exception):
    """Base of the wheel boards' errors."""


class BoardMissing(WheelBusError):
    """A board did not answer in time: unpowered, unplugged, wrong node ID or bitrate."""

    def __init__(self, sides: tuple[str, ...], what: str):
        super().__init__(f"no {what} from the {' and '.join(sides)} wheel board{'s' if len(sides) > 1 else ''}")
        self.sides = sides


# What a person does about a latched fault other than the watchdog's.
BOARD_FAULT_FIX = "check the motor, its wiring and its supply, then power-cycle the board"


def describe_faults(faults: Mapping[str, Fault]) -> str:
    """'right OVERCURRENT, left WATCHDOG|ENCODER'"""
    return ", ".join(f"{side} {fault.name}" for side, fault in faults.items())


class BoardFault(WheelBusError):
    """A board reports latched faults; it has disabled its motor."""

    def __init__(self, faults: Mapping[str, Fault]):
        super().__init__(f"wheel board fault: {describe_faults(faults)}; the board switched its motor off; "
                         f"fix: {BOARD_FAULT_FIX}")
        self.faults = dict(faults)


class ProtocolMismatch(WheelBusError):
    """A board speaks another protocol version, or did not take the configuration sent."""
