"""Emulated wheel boards (docs/wheel-protocol.md) and the buses they sit on.

board.py: one stateful board (encoder, current drive, watchdog, faults, heartbeat).
canbus.py: a simulated CAN bus with bit time and arbitration.
slcan.py: an SLCAN USB adapter in front of that bus, for firmware_mock.pty_link.PtyLink.
virtual.py: boards on a python-can bus (the virtual one), without timing.
"""

from mobets.firmware_mock.wheels.board import BoardConfig, WheelBoard
from mobets.firmware_mock.wheels.canbus import BusFrame, SimulatedBus, frame_bits
from mobets.firmware_mock.wheels.slcan import SlcanAdapter
from mobets.firmware_mock.wheels.virtual import BoardsOnBus

__all__ = ["BoardConfig", "BoardsOnBus", "BusFrame", "SimulatedBus", "SlcanAdapter", "WheelBoard", "frame_bits"]
