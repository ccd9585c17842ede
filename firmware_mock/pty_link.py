"""A pseudo-terminal with a device-side endpoint behind it.

The client (dynamixel-sdk, python-can's slcan) opens `link.path` as if it were a USB
serial adapter. Bytes it writes go to `endpoint.receive(data, now)`, which answers with
(time, bytes) pairs: what to send back, and when, so that an endpoint can model wire
time and return delays. `endpoint.tick(now)` is polled for output nobody asked for
(heartbeats). Times are time.monotonic() seconds.

The pty is set raw at once, and the link keeps its own slave fd open: otherwise bytes
written before the client opens are echoed in cooked mode, and the master reads EIO once
the client closes (docs/protocol-facts.md §8).
"""

from __future__ import annotations

import heapq
import os
import select
import threading
import time
import tty
from typing import Callable, Protocol

from mobets.firmware_mock.line_speed import line_speed

Output = list[tuple[float, bytes]]
DRAIN_LIMIT_S = 0.5  # what stop() gives the bytes already written (its join waits 2 s)


class Endpoint(Protocol):
    def receive(self, data: bytes, now: float) -> Output: ...

    def tick(self, now: float) -> Output: ...


class PtyLink:
    def __init__(self, endpoint: Endpoint, tick_interval: float = 0.005, fifo_priority: int | None = None,
                 on_line_speed: Callable[[int], None] | None = None):
        self.endpoint = endpoint
        # told the rate the client set on its end whenever it changes (a serial bus's baud)
        self.on_line_speed = on_line_speed
        self._line_speed: int | None = None
        self.tick_interval = tick_interval
        self.fifo_priority = fifo_priority  # SCHED_FIFO for the serving thread, if permitted
        self.scheduling_note: str | None = None  # why it was refused
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self.master)
        self.path = os.ttyname(self._slave)
        self._pending: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._stop = threading.Event()
        self._handling = False  # bytes read from the client, their replies not yet written
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def _schedule(self, output: Output) -> None:
        for when, data in output:
            if data:
                heapq.heappush(self._pending, (when, self._seq, data))
                self._seq += 1

    def _flush_due(self, now: float) -> None:
        # All that is due in one write: a Sync Read's statuses are due together in lock-step,
        # and each write is a system call here and a wake-up and a read on the host's side.
        due = []
        while self._pending and self._pending[0][0] <= now:
            due.append(heapq.heappop(self._pending)[2])
        if due:
            os.write(self.master, b"".join(due))

    def serve(self) -> None:
        """Serve until stop(); run it on a thread of its own (see start)."""
        if self.fifo_priority is not None:
            self._enter_fifo(self.fifo_priority)
        next_tick = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_tick:
                    self._schedule(self.endpoint.tick(now))
                    next_tick = now + self.tick_interval
                self._flush_due(now)
                deadline = min(next_tick, self._pending[0][0]) if self._pending else next_tick
                ready, _, _ = select.select([self.master], [], [], max(0.0, deadline - time.monotonic()))
                if ready:
                    self._handling = True
                    try:
                        data = os.read(self.master, 4096)
                    except OSError:  # the client side went away for good
                        data = b""
                    if data:
                        if self.on_line_speed is not None:
                            self._follow_line_speed()
                        self._schedule(self.endpoint.receive(data, time.monotonic()))
                        self._flush_due(time.monotonic())
                    self._handling = False
            self._drain()
        except BaseException as e:  # surfaced to whoever owns the link
            self.error = e
            raise

    def _follow_line_speed(self) -> None:
        speed = line_speed(self.master)  # one ioctl; the bytes just read were sent at it
        if speed is not None and speed != self._line_speed:
            self._line_speed = speed
            self.on_line_speed(speed)

    def input_pending(self, within_s: float) -> bool:
        """Whether bytes the client wrote are still to be handled, or replies due within
        `within_s` still to be written (those due later, a delay fault's, are not waited
        for). For another thread: lock-step orders one bus's replies after the other's to
        what the host sent it before."""
        try:  # not `if pending: pending[0]`: the serving thread may pop the last one in between
            due_soon = self._pending[0][0] <= time.monotonic() + within_s
        except IndexError:
            due_soon = False
        return self._handling or due_soon or bool(select.select([self.master], [], [], 0)[0])

    def _enter_fifo(self, priority: int) -> None:
        """A servo answers in hardware time; the thread that plays it should not queue
        behind the physics and the host's own helpers for a core. Linux applies this to
        the calling thread alone."""
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (PermissionError, OSError, AttributeError) as e:
            self.scheduling_note = (f"SCHED_FIFO not permitted for the pty server "
                                    f"({getattr(e, 'strerror', None) or e}); replies may wait for a core")

    def _drain(self) -> None:
        """Hand the device what the client wrote before the stop: a real servo acts on
        every byte that reached its wire, and a host that took a stale reply for the
        answer to its last torque off must not see that packet vanish with the emulator.
        Replies are dropped: the host that is stopping us no longer waits for them. Bounded:
        a client that keeps writing must not keep the emulator from stopping."""
        give_up = time.monotonic() + DRAIN_LIMIT_S
        while time.monotonic() < give_up and select.select([self.master], [], [], 0)[0]:
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            if not data:
                return
            self.endpoint.receive(data, time.monotonic())

    def start(self) -> PtyLink:
        self._thread = threading.Thread(target=self.serve, name=f"pty-link {self.path}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            if self._thread.is_alive():  # closing now could hand its fd to someone else
                return
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> PtyLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
