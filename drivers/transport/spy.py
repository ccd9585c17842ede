"""spy://<inner url>[&file=PATH] — a wiretap: hexdump every byte in and out of any transport.

pyserial's protocol_spy does this for its native Serial only; this one wraps any of our
transports (an XBee API link shows the Dynamixel bytes, not the radio frames). The line
format is pyserial's, from its own hexdump generator:

    000000.012 TX   0000  FF FF FD 00 01 07 00 02  84 00 04 00 1D 15           ................

Times are seconds since open, on the monotonic clock. Empty reads (timeouts) are not
logged: a poll loop would fill the file with them.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from mobets.drivers.transport.base import Transport
from mobets.drivers.transport.url import TransportUrl
from mobets.drivers.transport.registry import make_transport  # names backends by string: no circle
from serial.urlhandler.protocol_spy import hexdump

SPY_OPTIONS = {"file"}


class SpyTransport(Transport):
    def __init__(self, inner: Transport, file: str | None = None, url: str | None = None, output: TextIO | None = None):
        super().__init__(url or f"spy://{inner.url}", inner.baud)
        self.inner = inner
        self.real_uart = inner.real_uart
        self._file = file
        self._output = output
        self._owns_output = False
        self._t0 = time.monotonic()

    @classmethod
    def from_url(cls, url: TransportUrl, baud: int) -> SpyTransport:
        inner = make_transport(url.without(SPY_OPTIONS).inner(), baud)
        return cls(inner, url.option("file"), url.text)

    def _line(self, label: str, text: str) -> None:
        self._output.write(f"{time.monotonic() - self._t0:010.3f} {label:4} {text}\n")
        self._output.flush()

    def _dump(self, label: str, data: bytes) -> None:
        for offset, row in hexdump(data):
            self._line(label, f"{offset:04X}  {row}")

    def _open(self) -> tuple[str, ...]:
        if self._output is None:
            if self._file:
                self._output = open(self._file, "a", encoding="ascii")
                self._owns_output = True
            else:
                self._output = sys.stderr
        self._t0 = time.monotonic()
        try:
            self.inner.open()
        except BaseException:
            self._release_output()
            raise
        self._line("OPEN", f"{self.inner.url} {self.inner.baud} Bd")
        return self.inner.warnings

    def _close(self) -> None:
        self.inner.close()
        self._line("CLOS", self.inner.url)
        self._release_output()

    def _release_output(self) -> None:
        if self._owns_output:
            self._output.close()
            self._output, self._owns_output = None, False

    def _write(self, data: bytes) -> int:
        self._dump("TX", data)
        return self.inner.write(data)

    def _read(self, n: int, timeout: float | None) -> bytes:
        data = self.inner.read(n, timeout)
        if data:
            self._dump("RX", data)
        return data

    def _in_waiting(self) -> int:
        return self.inner.in_waiting

    def _reset_input(self) -> None:
        self._line("Q-RX", "reset_input_buffer")
        self.inner.reset_input_buffer()

    def _set_baud(self, baud: int) -> None:
        self._line("BAUD", str(baud))
        self.inner.baud = baud

    def _estimate_latency_s(self) -> float:
        return self.inner.latency_s
