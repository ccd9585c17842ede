"""`mobets run`'s parent while the loop runs: it drains the telemetry ring and the loop's
pipe, feeds the live view and the progress line, and watches the emulated robot's lag.

It never holds the loop up: the ring drops rows rather than wait for it, and the loop
reads the stop request (a shared value) at its next tick.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from mobets import log
from mobets.emulator_watch import EmulatorWatch
from mobets.loop.cpu import CpuWindow
from mobets.loop.failure import LoopFailure
from mobets.loop.monitor import LoopMonitor
from mobets.loop.process import LoopHandle
from mobets.loop.rows import WIDTH
from mobets.run.partial import PartialRun
from mobets.telemetry.ring import TelemetryRing

POLL_S = 0.02
PROGRESS_EVERY_S = 0.5


def warn(line: str | None, tty: bool) -> None:
    if line is None:
        return
    if tty:  # over the progress line, which its next update redraws
        sys.stderr.write("\r\x1b[K")
        sys.stderr.flush()
    log.get().warning(line, extra={"raw": True})


class Drain:
    def __init__(self, ring: TelemetryRing, loop: LoopHandle, telemetry, monitor: LoopMonitor,
                 watch: EmulatorWatch | None, cpu: CpuWindow, tty: bool, partial: PartialRun | None = None):
        self.ring, self.loop, self.telemetry, self.monitor = ring, loop, telemetry, monitor
        self.partial = partial  # the ticks on disk as they come (a killed run leaves them)
        self.watch, self.cpu, self.tty = watch, cpu, tty
        self.chunks: list[np.ndarray] = []
        self.result: dict | None = None
        self.error: LoopFailure | None = None
        self._last_progress = 0.0
        self._stop_sent = False

    @property
    def rows(self) -> np.ndarray:
        return np.concatenate(self.chunks) if self.chunks else np.empty((0, WIDTH))

    def run(self) -> None:
        """Until the loop reports its result or an error, or its process ends."""
        while True:
            self._take_rows()
            if self.partial is not None:
                self.partial.flush_due()
            self._take_messages()
            if self.watch is not None and self.watch.check(self.monitor.t) and not self._stop_sent:
                self.loop.request_stop()
                self._stop_sent = True
            if self.result is not None or self.error is not None or not self.loop.proc.is_alive():
                break
            time.sleep(POLL_S)
        self.loop.proc.join(timeout=30)
        self._take_rows()
        warn(self.monitor.warning(math.inf), self.tty)  # what the throttle still held back

    def _take_rows(self) -> None:
        got = self.ring.pop()
        if not len(got):
            return
        self.chunks.append(got)
        if self.partial is not None:
            self.partial.append(got)
        if self.telemetry is not None:
            self.telemetry.submit_rows(got)
        self.monitor.feed(got)
        now = time.monotonic()
        warn(self.monitor.warning(now), self.tty)
        if self.tty and now - self._last_progress > PROGRESS_EVERY_S and not log.quiet():
            sys.stderr.write(self.monitor.progress_line())
            sys.stderr.flush()
            self._last_progress = now

    def _take_messages(self) -> None:
        conn = self.loop.conn
        while conn.poll():
            try:
                kind, payload = conn.recv()
            except EOFError:  # the child closed its end: it has finished, or died
                break
            if kind == "note":
                log.get().info(payload)
            elif kind == "running":  # control starts: the lag and the CPU count from here
                if self.watch is not None:
                    self.watch.arm()
                self.cpu.start()
            elif kind == "result":
                self.result = payload
                if self.watch is not None:
                    self.watch.end()
                self.cpu.stop()
            elif kind == "error":
                self.error = payload
