"""The seam between the pure frames and python-can: its Message, and opening its bus."""

from __future__ import annotations

from typing import Any

import can
from mobets.drivers.wheels.frames import RawFrame, UnknownFrame


def to_can_message(frame: RawFrame) -> can.Message:
    arbitration_id, data = frame
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def from_can_message(msg: can.Message) -> RawFrame:
    """(arbitration_id, data) of a classic standard data frame.

    :raises UnknownFrame: an extended, remote, error or FD frame, which this protocol
        never sends, so it belongs to another device.
    """
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
        raise UnknownFrame("not a classic standard data frame", msg.arbitration_id, bytes(msg.data or b""))
    return msg.arbitration_id, bytes(msg.data)


def open_can_bus(interface: str, channel: str, bitrate: int, **kwargs: Any) -> can.BusABC:
    """A python-can bus for the wheel boards. `slcan` opens python-can's slcan interface
    through FastSlcanBus, which keeps its protocol and fixes its per-byte reads and its
    drain after every write (drivers/wheels/slcan_bus.py); any other interface is
    python-can's own."""
    if interface == "slcan":
        from mobets.drivers.wheels.slcan_bus import FastSlcanBus

        return FastSlcanBus(channel=channel, bitrate=bitrate, **kwargs)
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate, **kwargs)
