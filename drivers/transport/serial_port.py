"""serial:// and pty:// — a local tty through pyserial, read with select().

pyserial opens and configures the tty (raw mode, baud, the exclusive flock); reads go
straight to the fd with select() + os.read, so a wait costs no CPU and returns with the
first byte. A pty takes any baud and moves bytes at memory speed: its wire time is not
real and has to be modelled by whoever plays the device (docs/protocol-facts.md §8).
"""

from __future__ import annotations

import logging
import os
import select
from dataclasses import dataclass

import serial
from mobets.drivers.transport.base import Transport
from mobets.drivers.transport.errors import (
    PortDisconnected,
    TransportError,
    WriteStalled,
    port_error,
)
from mobets.drivers.transport.fd_write import write_all
from mobets.drivers.transport.ftdi import ftdi_latency_warning, read_latency_timer
from mobets.drivers.transport.url import TransportUrl, flag, number

LOG = logging.getLogger(__name__)

USB_FRAME_S = 1e-3  # a USB full-speed frame: the floor for any USB-serial adapter
PTY_LATENCY_S = 1e-3  # a peer process or thread on this host: wake-ups, the GIL, not wires

# A packet's bytes that the tty cannot take for this long: the device is not reading.
WRITE_TIMEOUT_S = 0.5

SERIAL_OPTIONS = frozenset({"latency_ms", "exclusive", "low_latency"})


@dataclass(frozen=True)
class SerialConfig:
    path: str
    exclusive: bool = True  # flock, so a second program sharing the bus fails loudly at open
    low_latency: bool = False  # ask the driver for ASYNC_LOW_LATENCY (FTDI: 1 ms timer)
    latency_s: float | None = None  # override the estimate
    sysfs_root: str = "/sys"

    @classmethod
    def from_url(cls, url: TransportUrl) -> SerialConfig:
        url.check_options(SERIAL_OPTIONS)
        ms = number(url, "latency_ms", None)
        return cls(
            path=url.path,
            exclusive=flag(url, "exclusive", True),
            low_latency=flag(url, "low_latency", False),
            latency_s=None if ms is None else ms / 1000.0,
        )


def is_pty(path: str) -> bool:
    return os.path.realpath(path).startswith("/dev/pts/")


class SerialTransport(Transport):
    def __init__(self, config: SerialConfig, baud: int, url: str | None = None):
        super().__init__(url or config.path, baud, config.latency_s)
        self.config = config
        self.real_uart = not is_pty(config.path)
        self._ser: serial.Serial | None = None
        self._fd = -1

    @classmethod
    def from_url(cls, url: TransportUrl, baud: int) -> SerialTransport:
        return cls(SerialConfig.from_url(url), baud, url.text)

    def _open(self) -> list[str]:
        path = self.config.path
        try:
            self._ser = serial.Serial(path, self.baud, timeout=0, exclusive=self.config.exclusive)
        except (serial.SerialException, OSError) as e:
            raise (port_error(path, e) or TransportError(path, f"cannot open: {e}")) from e
        self._fd = self._ser.fileno()
        warnings = []
        if self.config.low_latency and self.real_uart:
            try:
                self._ser.set_low_latency_mode(True)
            except (ValueError, OSError) as e:
                warnings.append(f"{path}: the driver refused low-latency mode ({e})")
        if self.real_uart:
            slow = ftdi_latency_warning(path, self.config.sysfs_root)
            if slow:
                warnings.append(slow)
        for w in warnings:
            LOG.warning(w)
        return warnings

    def _close(self) -> None:
        if self._ser is not None:
            self._ser.close()
        self._ser, self._fd = None, -1

    def _write(self, data: bytes) -> int:
        # Straight to the fd, not pyserial's write: see fd_write.
        try:
            sent = write_all(self._fd, data, WRITE_TIMEOUT_S)
        except OSError as e:
            raise PortDisconnected(self.config.path, f"write failed ({e}); is the device still connected?") from e
        if sent < len(data):
            raise WriteStalled(self.config.path, f"only {sent} of {len(data)} bytes went out in {WRITE_TIMEOUT_S:g} s: "
                               "the device is not taking data; check that it is powered and its cable")
        return sent

    def _read(self, n: int, timeout: float | None) -> bytes:
        ready, _, _ = select.select([self._fd], [], [], timeout)
        if not ready:
            return b""
        try:
            data = os.read(self._fd, n)
        except BlockingIOError:
            return b""
        except OSError as e:  # EIO: unplugged, or the pty's other side closed
            raise PortDisconnected(self.config.path, f"read failed ({e}); is the device still connected?") from e
        if not data:  # readable but empty: the device is gone
            raise PortDisconnected(self.config.path, "the device reports data but returns none; was it unplugged?")
        return data

    def _in_waiting(self) -> int:
        return self._ser.in_waiting

    def _reset_input(self) -> None:
        self._ser.reset_input_buffer()

    def _set_baud(self, baud: int) -> None:
        self._ser.baudrate = baud

    def _estimate_latency_s(self) -> float:
        if not self.real_uart:
            return PTY_LATENCY_S
        ms = read_latency_timer(self.config.path, self.config.sysfs_root)
        return USB_FRAME_S if ms is None else max(ms, 1) / 1000.0

    def fileno(self) -> int:
        return self._fd


class PtyTransport(SerialTransport):
    """pty:// — a pseudo-terminal whatever its path; never a real UART, never FTDI."""

    def __init__(self, config: SerialConfig, baud: int, url: str | None = None):
        super().__init__(config, baud, url)
        self.real_uart = False
