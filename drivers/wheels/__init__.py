"""The wheel boards over CAN (docs/wheel-protocol.md).

frames.py holds the pure codecs that the host and the emulated boards share; client.py
is the host side over any python-can bus; unwrap.py makes the 32-bit counter continuous.

The host side's names are loaded when first asked for, so that `drivers.wheels.frames`
(the emulated boards' codec) comes without python-can and the client.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "BusSettings": "client", "WheelBoards": "client", "WheelBusCounters": "client", "WheelDrive": "client",
    "WheelReading": "client", "WheelState": "client",
    "BoardFault": "errors", "BoardMissing": "errors", "ProtocolMismatch": "errors", "WheelBusError": "errors",
    "FrameError": "frames", "MalformedFrame": "frames", "UnknownFrame": "frames",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # asked once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
