"""Our transports as pyserial URL handlers, so code that opens `serial.serial_for_url`
(python-can's slcan interface among others) can use xbee://, pty:// and tap:// links.

pyserial imports `<package>.protocol_<scheme>` for each package in
`serial.protocol_handler_packages`. Ours are appended after pyserial's own, so its spy://,
loop:// and socket:// keep their meaning; our wiretap answers to tap:// there.

`TransportSerial` adapts a Transport to pyserial's SerialBase: pyserial's timeout rules on
top (None blocks, 0 polls, t waits up to t seconds for all `size` bytes), our select-based
reads underneath.
"""

from __future__ import annotations

import serial
from serial.serialutil import (
    PortNotOpenError,
    SerialBase,
    SerialException,
    Timeout,
    to_bytes,
)

from mobets.drivers.transport.registry import open_transport

PACKAGE = __name__


def register_url_handlers() -> None:
    """Let serial.serial_for_url open xbee://, pty:// and tap:// URLs. Safe to call twice."""
    if PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(PACKAGE)


class TransportSerial(SerialBase):
    def __init__(self, *args, **kwargs):
        self._transport = None
        super().__init__(*args, **kwargs)

    @property
    def transport(self):
        return self._transport

    def open(self) -> None:
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.is_open:
            raise SerialException("Port is already open.")
        self._transport = open_transport(self._port, self._baudrate)
        self.is_open = True

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
        self.is_open = False

    def _reconfigure_port(self, force_update: bool = False) -> None:
        if self._transport is not None and self.is_open and self._transport.baud != self._baudrate:
            self._transport.baud = self._baudrate

    @property
    def in_waiting(self) -> int:
        self._check()
        return self._transport.in_waiting

    def read(self, size: int = 1) -> bytes:
        self._check()
        out = bytearray()
        timeout = Timeout(self._timeout)
        while len(out) < size:
            left = None if timeout.is_infinite else timeout.time_left()
            out += self._transport.read(size - len(out), left)
            if timeout.expired():
                break
        return bytes(out)

    def write(self, data) -> int:
        self._check()
        return self._transport.write(to_bytes(data))

    def flush(self) -> None:
        self._check()  # writes are synchronous: nothing is left to flush

    def reset_input_buffer(self) -> None:
        self._check()
        self._transport.reset_input_buffer()

    def reset_output_buffer(self) -> None:
        self._check()

    # Modem lines do not exist on these links; pyserial calls these on open and setters.
    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True

    def _check(self) -> None:
        if not self.is_open:
            raise PortNotOpenError()
