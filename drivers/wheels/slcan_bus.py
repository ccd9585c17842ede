"""python-can's slcan interface, with its read and write fixed for a control loop.

python-can 4.6's `SlcanBus._read` takes the line one byte at a time: a `read(1)` per byte,
each a select() and a read() underneath, so one cycle's four reply lines (~72 bytes) cost
~150 system calls, and `_write` drains the port (tcdrain) after every frame, which blocks
for the adapter to take the bytes. At 500 Hz that is most of a period.

And `recv(timeout=0)`, the poll a loop makes between another bus's replies, gave None
whenever the next line was an adapter's acknowledgement of a transmit ("z\r"), though the
frames behind it had arrived: `_read` passes over those acknowledgements to the next line
that has come.

`FastSlcanBus` keeps python-can's parsing, framing, bit-rate and open/close handling, and
replaces only those two: `_read` takes whatever has arrived in one read and splits it into
lines itself, keeping the remainder for the next call; `_write` hands the line to the
kernel and returns, as the kernel sends it anyway, and on a local tty goes straight to
its fd (drivers.transport.fd_write: pyserial 3.5's write costs a select() per line and can
report a timeout for a line that went out). A full adapter buffer is back-pressure: what
it has no room for waits, in order, ahead of the next line, and fails only once it has
waited BACKLOG_LIMIT_S; a line a noisy link broke is dropped and counted, not raised.
Register name: `interface="mobets-slcan"`
(see pyproject's `can.interface` entry point); `slcan` keeps python-can's own.
"""

from __future__ import annotations

import os
import time

import serial
from can.exceptions import CanOperationError, error_check
from can.interfaces.slcan import slcanBus
from mobets.drivers.transport.fd_write import write_all
from mobets.drivers.transport.urlhandler import register_url_handlers

# A full adapter buffer is back-pressure, as a late reply is: ridden out this long, then an error.
BACKLOG_LIMIT_S = 0.1
# What an adapter answers to a transmit ('t'/'T'): no frame, nothing for recv to return.
TRANSMIT_ACKS = frozenset({"z\r", "Z\r"})
# python-can sleeps 2 s after opening an slcan port, for adapters (Arduino-based ones) that
# reset when their port opens. A pseudo-terminal or an in-process link has no adapter to
# wait for: over the emulator that sleep was most of a short run's start-up.
ADAPTERLESS_SCHEMES = ("pty://", "null://", "loop://")


def has_no_adapter(channel: str) -> bool:
    """Whether `channel` is a link with no adapter behind it: a pseudo-terminal (a path under
    /dev/pts, or our pty:// URL of one) or an in-process link (null://, loop://)."""
    if channel.startswith(ADAPTERLESS_SCHEMES):
        return True
    if "://" in channel:
        return False  # a radio, a socket: something real is at the other end
    return os.path.realpath(channel).startswith("/dev/pts/")


class FastSlcanBus(slcanBus):
    """An slcan bus whose reads take whole chunks and whose writes never drain. Its channel
    may be any of our transport URLs too (xbee://, pty://, null://): python-can opens it with
    pyserial's serial_for_url, which our URL handlers serve."""

    def __init__(self, channel: str, *args, backlog_limit_s: float = BACKLOG_LIMIT_S, **kwargs):
        register_url_handlers()
        self.garbled_lines = 0  # lines the link broke: dropped (slcan has no checksum)
        # Back-pressure: what the adapter had no room for, sent first at the next write; a
        # write that finds it there does not wait. Only a backlog older than the limit fails.
        self.backlog_limit_s = backlog_limit_s
        self.writes_deferred = 0
        self._backlog = b""
        self._backlog_since: float | None = None
        if "sleep_after_open" not in kwargs and has_no_adapter(channel):
            kwargs["sleep_after_open"] = 0.0
        super().__init__(channel, *args, **kwargs)

    def _recv_internal(self, timeout: float | None):
        """python-can's parse, but a line that a noisy link broke (a bad hex digit, a cut
        line, a byte that is not ASCII) is dropped and counted as a lost frame; python-can
        4.6 raises a bare ValueError or IndexError out of recv() for it, which ended a run."""
        try:
            return super()._recv_internal(timeout)
        except (ValueError, IndexError):  # IndexError: a line cut shorter than its fields (fuzzing found it)
            self.garbled_lines += 1
            return None, False

    def _read(self, timeout: float | None) -> str | None:
        line = self._read_line(timeout)
        while line in TRANSMIT_ACKS:
            line = self._read_line(0.0)  # what has come behind it; recv's own loop waits for more
        return line

    def _read_line(self, timeout: float | None) -> str | None:
        line = self._take_line()
        if line is not None:
            return line
        expiry = serial.Timeout(timeout)
        port = self.serialPortOrig
        with error_check("Could not read from serial device"):
            while True:
                waiting = port.in_waiting
                # Whatever is there now, in one read; else wait (up to the port's own short
                # timeout) for the first byte of the next line, unless the time is up: a poll
                # (timeout 0) that waited the port's 1 ms each time held the loop from the
                # servos' replies that had come meanwhile, up to 3 ms of every cycle.
                if waiting:
                    chunk = port.read(waiting)
                elif timeout is not None and expiry.expired():
                    return None
                else:
                    chunk = port.read(1)
                if chunk:
                    self._buffer.extend(chunk)
                    line = self._take_line()
                    if line is not None:
                        return line
                if expiry.expired():
                    return None

    def _take_line(self) -> str | None:
        buf = self._buffer
        ends = [i for i in (buf.find(self._OK), buf.find(self._ERROR)) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        raw = bytes(buf[:end])
        del buf[:end]  # taken whatever it holds: a garbled line must not stay at the front
        return raw.decode("ascii", errors="replace")  # a non-ASCII byte fails the parse, not the read

    def _write(self, string: str) -> None:
        port = self.serialPortOrig
        line = string.encode() + self.LINE_TERMINATOR
        fd = getattr(port, "fd", None)  # a local tty (pyserial's PosixSerial); URLs such as socket:// have none
        if not isinstance(fd, int) or fd < 0:
            with error_check("Could not write to serial device"):
                port.write(line)
            return
        data = self._backlog + line
        with error_check("Could not write to serial device"):
            sent = write_all(fd, data, 0.0 if self._backlog else port.write_timeout)
        self._backlog = data[sent:]
        if not self._backlog:
            self._backlog_since = None
            return
        self.writes_deferred += 1
        now = time.monotonic()
        self._backlog_since = self._backlog_since or now
        if now - self._backlog_since > self.backlog_limit_s:
            waited, self._backlog, self._backlog_since = now - self._backlog_since, b"", None  # said once
            raise CanOperationError(
                f"the wheel boards' adapter has taken no bytes for {1e3 * waited:.0f} ms: its buffer is full and "
                "nothing reads it; check the adapter and its USB link")
