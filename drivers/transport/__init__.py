"""Host-side links to the robot's devices, chosen by URL (see registry.open_transport).

A config names a link as data (`pty:///dev/pts/3`, `xbee:///dev/ttyUSB0?mode=api&...`),
so moving from the emulator to hardware is a change of string. `register_url_handlers()`
makes the same URLs work in pyserial's serial_for_url, so python-can's slcan rides them.
"""

from mobets.drivers.transport.base import Transport
from mobets.drivers.transport.errors import (
    InvalidTransportUrl,
    PortBusy,
    PortDisconnected,
    PortNotFound,
    PortPermissionDenied,
    TransportClosed,
    TransportError,
    WriteStalled,
    XBeeDeliveryError,
    port_error,
)
from mobets.drivers.transport.ftdi import ftdi_latency_warning, read_latency_timer
from mobets.drivers.transport.registry import make_transport, open_transport
from mobets.drivers.transport.url import TransportUrl, parse_url
from mobets.drivers.transport.urlhandler import register_url_handlers

__all__ = [
    "InvalidTransportUrl",
    "PortBusy",
    "PortDisconnected",
    "PortNotFound",
    "PortPermissionDenied",
    "Transport",
    "TransportClosed",
    "TransportError",
    "TransportUrl",
    "WriteStalled",
    "XBeeDeliveryError",
    "ftdi_latency_warning",
    "make_transport",
    "open_transport",
    "parse_url",
    "port_error",
    "read_latency_timer",
    "register_url_handlers",
]
