"""The wheel boards over CAN (docs/wheel-protocol.md).

frames.py holds the pure codecs that the host and the emulated boards share; client.py
is the host side over any python-can bus; unwrap.py makes the 32-bit counter continuous.
"""

from drivers.wheels.client import BusSettings, WheelBoards, WheelBusCounters, WheelReading, WheelState
from drivers.wheels.errors import BoardFault, BoardMissing, ProtocolMismatch, WheelBusError
from drivers.wheels.frames import FrameError, MalformedFrame, UnknownFrame

__all__ = [
    "BoardFault",
    "BoardMissing",
    "BusSettings",
    "FrameError",
    "MalformedFrame",
    "ProtocolMismatch",
    "UnknownFrame",
    "WheelBoards",
    "WheelBusCounters",
    "WheelBusError",
    "WheelReading",
    "WheelState",
]
