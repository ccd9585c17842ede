"""Emulated Dynamixel MX-64 servos: the device side of the Dynamixel wire.

`Mx64` is one stateful servo (control table memory and the firmware's rules, no physics);
`DynamixelBus` puts several on one wire and serves them to a host as a PtyLink Endpoint,
so the unmodified dynamixel-sdk can talk to them over a pseudo-terminal.
"""

from mobets.firmware_mock.dynamixel.bus import DynamixelBus, reply_schedule
from mobets.firmware_mock.dynamixel.control_table import (
           MX64_P1,
           MX64_P2,
           ControlTable,
           Item,
           OperatingMode,
)
from mobets.firmware_mock.dynamixel.device import Mx64, Present
from mobets.firmware_mock.dynamixel.errors import HardwareError, InstructionFault

__all__ = ["DynamixelBus", "reply_schedule", "MX64_P1", "MX64_P2", "ControlTable", "Item", "OperatingMode",
           "InstructionFault", "HardwareError", "Mx64", "Present"]
