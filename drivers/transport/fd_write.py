"""Writing a whole packet to a tty fd: at once when the kernel has room, waiting only when it has not.

pyserial 3.5's `Serial.write` (serialposix.py) costs a select() after every os.write, even
one the kernel took whole, and when a write timeout is set it checks the clock after that
write: a process preempted for longer than the timeout between the two (a loaded 2-core
host, a few ms) gets SerialTimeoutException for bytes that did go out. python-can's slcan
sets the write timeout from `send(timeout=...)`, so that turned back-pressure that never
happened into "Could not write to serial device" and a safe stop.

`write_all` writes straight to the (non-blocking) fd, waits for room only when the kernel
took less than all of it (a full tty buffer: real back-pressure), and gives up only with
bytes still unsent at the deadline.
"""

from __future__ import annotations

import os
import select
import time

_clock = time.monotonic  # a name of its own, so that a test can stand in a clock for it alone


def write_all(fd: int, data: bytes | bytearray | memoryview, timeout_s: float | None) -> int:
    """Write data to fd; returns how many bytes went out: all of them unless the fd had no
    room for the rest for `timeout_s` seconds (None: wait as long as it takes)."""
    view = memoryview(data)
    sent, total = 0, len(view)
    deadline = None if timeout_s is None else _clock() + timeout_s
    while sent < total:
        try:
            sent += os.write(fd, view[sent:])
            continue
        except (BlockingIOError, InterruptedError):
            pass
        left = None if deadline is None else deadline - _clock()
        if left is not None and left <= 0.0:
            break
        select.select([], [fd], [], left)
    return sent
