"""The Transport contract: a byte pipe to a device, with the timing facts a caller needs.

Like python-can's BusABC, the public methods live here and own the bookkeeping (open
state, argument checks, the empty-read shortcut); a backend implements one small private
method per operation. Reads block in select() for at most `timeout` and return as soon as
at least one byte is there, so a caller's wait costs no CPU.
"""

from __future__ import annotations

import abc
from collections.abc import Iterable

from mobets.drivers.transport.errors import TransportClosed

BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop


class Transport(abc.ABC):
    """A byte link to a device. Create it closed; open() it, or use it as a context manager."""

    #: True when a UART clocks the bytes out at `baud` (so the baud limits what the SDK may
    #: ask for). A pty accepts any baud and moves bytes at memory speed.
    real_uart: bool = False

    def __init__(self, url: str, baud: int, latency_s: float | None = None):
        if baud <= 0:
            raise ValueError(f"{url}: baud must be positive, got {baud}")
        self.url = url
        self._baud = int(baud)
        self._latency_override = latency_s
        self._open_now = False
        self.warnings: tuple[str, ...] = ()

    # --- lifecycle -----------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._open_now

    def open(self) -> Transport:
        """Open the link; raises a TransportError subclass naming the port and the fix."""
        if not self._open_now:
            self.warnings = tuple(self._open() or ())
            self._open_now = True
        return self

    def close(self) -> None:
        """Close the link; closing twice is allowed."""
        if self._open_now:
            self._open_now = False
            self._close()

    def __enter__(self) -> Transport:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- data ----------------------------------------------------------------------------

    def write(self, data: bytes | bytearray | Iterable[int]) -> int:
        """Send all of data; returns the number of bytes accepted by the link."""
        self._check_open()
        data = bytes(data)
        return self._write(data) if data else 0

    def read(self, n: int, timeout: float | None) -> bytes:
        """Up to n bytes; waits at most timeout seconds (None: forever) for the first one."""
        self._check_open()
        if n <= 0:
            return b""
        if timeout is not None and timeout < 0:
            timeout = 0.0
        return self._read(n, timeout)

    @property
    def in_waiting(self) -> int:
        self._check_open()
        return self._in_waiting()

    def reset_input_buffer(self) -> None:
        self._check_open()
        self._reset_input()

    # --- timing facts --------------------------------------------------------------------

    @property
    def baud(self) -> int:
        return self._baud

    @baud.setter
    def baud(self, value: int) -> None:
        if value <= 0:
            raise ValueError(f"{self.url}: baud must be positive, got {value}")
        self._baud = int(value)
        if self._open_now:
            self._set_baud(self._baud)

    @property
    def latency_s(self) -> float:
        """One-way link latency (seconds) beyond the bytes' wire time, for timeouts."""
        if self._latency_override is not None:
            return self._latency_override
        return self._estimate_latency_s()

    def wire_time(self, n_bytes: int) -> float:
        return n_bytes * BITS_PER_BYTE / self._baud

    def __repr__(self) -> str:
        state = "open" if self._open_now else "closed"
        return f"<{type(self).__name__} {self.url} {self._baud} Bd {state}>"

    def _check_open(self) -> None:
        if not self._open_now:
            raise TransportClosed(self.url, "the transport is not open (call open() first)")

    # --- one small method per operation, per backend --------------------------------------

    @abc.abstractmethod
    def _open(self) -> Iterable[str] | None:
        """Open; return warnings worth showing a person (e.g. a slow FTDI latency timer)."""

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def _write(self, data: bytes) -> int: ...

    @abc.abstractmethod
    def _read(self, n: int, timeout: float | None) -> bytes: ...

    @abc.abstractmethod
    def _in_waiting(self) -> int: ...

    @abc.abstractmethod
    def _reset_input(self) -> None: ...

    @abc.abstractmethod
    def _set_baud(self, baud: int) -> None: ...

    @abc.abstractmethod
    def _estimate_latency_s(self) -> float: ...
