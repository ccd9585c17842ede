"""Boards on a python-can bus (the virtual one in tests), without bus timing.

python-can's virtual bus copies each message to every other bus on its channel at once;
it models neither bit time nor arbitration. This bridge feeds the boards what arrives on
its own bus and sends back what they answer, in the order of the times they give.

Two ways to drive it: `poll(now)` from the test, with a clock the test owns (watchdog and
heartbeat timing become exact and repeatable), or `start()` a thread on a real clock, for
a host that must get answers while it waits (configure()).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import can
from mobets.drivers.wheels.can_io import from_can_message, to_can_message
from mobets.drivers.wheels.frames import RawFrame, UnknownFrame
from mobets.firmware_mock.wheels.canbus import CanNode


class BoardsOnBus:
    def __init__(self, bus: can.BusABC, boards: Sequence[CanNode]):
        self.bus = bus
        self.boards = list(boards)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None

    def poll(self, now: float) -> int:
        """Hand every waiting frame to the boards, then tick them; returns frames taken."""
        taken = 0
        while (msg := self.bus.recv(timeout=0)) is not None:
            taken += 1
            self._deliver(msg, now)
        self.tick(now)
        return taken

    def tick(self, now: float) -> None:
        for board in self.boards:
            self._emit(board.tick(now))

    def _deliver(self, msg: can.Message, now: float) -> None:
        try:
            frame = from_can_message(msg)
        except UnknownFrame:
            return  # extended, remote or FD: nothing a board understands
        for board in self.boards:
            self._emit(board.receive(frame, now))

    def _emit(self, output: list[tuple[float, RawFrame]]) -> None:
        for _, frame in sorted(output, key=lambda item: item[0]):
            self.bus.send(to_can_message(frame))

    # --- threaded ----------------------------------------------------------------------------

    def start(self, clock: Callable[[], float] = time.monotonic, interval: float = 0.001) -> BoardsOnBus:
        def serve() -> None:
            try:
                while not self._stop.is_set():
                    msg = self.bus.recv(timeout=interval)
                    if msg is not None:
                        self._deliver(msg, clock())
                    self.tick(clock())
            except BaseException as e:  # surfaced to the test that owns the bridge
                self.error = e
                raise

        self._stop.clear()
        self._thread = threading.Thread(target=serve, name="wheel-boards", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self) -> BoardsOnBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
