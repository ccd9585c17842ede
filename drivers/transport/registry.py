"""open_transport(url, baud): the one place a URL scheme becomes a transport class.

Backends are named as (module, factory) strings and imported on first use, as python-can's
interface registry does, so that opening a serial port never imports digi-xbee.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from mobets.drivers.transport.base import Transport
from mobets.drivers.transport.errors import InvalidTransportUrl
from mobets.drivers.transport.url import TransportUrl, parse_url

DEFAULT_BAUD = 1_000_000

BACKENDS: dict[str, tuple[str, str]] = {
    "serial": ("mobets.drivers.transport.serial_port", "SerialTransport.from_url"),
    "pty": ("mobets.drivers.transport.serial_port", "PtyTransport.from_url"),
    "xbee": ("mobets.drivers.transport.xbee", "from_url"),
    "null": ("mobets.drivers.transport.null_modem", "NullModemTransport.from_url"),  # in-process
    "spy": ("mobets.drivers.transport.spy", "SpyTransport.from_url"),
    "tap": ("mobets.drivers.transport.spy", "SpyTransport.from_url"),  # spy's name in pyserial
}


def _factory(scheme: str, url: str) -> Callable[[TransportUrl, int], Transport]:
    try:
        module, name = BACKENDS[scheme]
    except KeyError:
        raise InvalidTransportUrl(url, f"unknown scheme {scheme!r}; known: {', '.join(sorted(BACKENDS))}") from None
    obj = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def make_transport(url: str, baud: int = DEFAULT_BAUD) -> Transport:
    """The transport for url, not yet open."""
    parsed = parse_url(url)
    return _factory(parsed.scheme, url)(parsed, baud)


def open_transport(url: str, baud: int = DEFAULT_BAUD) -> Transport:
    """The transport for url, opened: serial:///dev/ttyUSB0 (or the bare path), pty://,
    xbee://...?mode=transparent|api..., spy://<url>?file=... (see each backend's module)."""
    return make_transport(url, baud).open()
