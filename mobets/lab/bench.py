"""`mobets bench`: the bus cycle of `mobets run`, timed against its bytes-on-wire limit.

One cycle is what the control loop does every period, on the same RobotHardware: the
wheels' SYNC, the arm's Sync Read of Present Current, Velocity and Position (the boards'
frames taken in between the servos' statuses), then the boards' setpoints and the Sync
Write of Goal Current. Every setpoint is zero: the motors are enabled (the loop's write
needs them active) but drive nothing, and they are switched off at the end and on every
way out. The limit is the slower wire's bytes at its rate (the two buses are two wires);
p50 against it says what the adapter, the OS and Python cost, and 1 / p99 the rate a loop
can hold with a period to spare for its compute.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.drivers.wheels import frames as wheel_frames
from mobets.hardware import RobotHardware

BITS_PER_BYTE = 10  # start, 8 data, stop


def dxl_cycle_bytes(protocol: int, servos: int) -> tuple[int, int]:
    """(read, whole cycle) bytes on the servos' wire (docs/performance-notes.md §2). P2: a
    Sync Read of 10 bytes at 126 and its statuses (11 + data), the Sync Write of 2-byte goals.
    P1: a Bulk Read of 6 bytes at 36 (3 parameters per servo) and statuses of 6 + data, the
    Sync Write of Goal Torque."""
    if protocol == 2:
        read = (14 + servos) + servos * (11 + 10)
        return read, read + (14 + 3 * servos)
    read = (6 + 1 + 3 * servos) + servos * (6 + 6)
    return read, read + (8 + 3 * servos)


# A control cycle's frames: a SYNC, and each board's ENCODER, DRIVE and SETPOINT.
CYCLE_DLCS = (wheel_frames.Kind.SYNC.length,
              *(wheel_frames.Kind.ENCODER.length, wheel_frames.Kind.DRIVE.length, wheel_frames.Kind.SETPOINT.length) * 2)


def can_cycle_bits(dlcs: tuple[int, ...] = CYCLE_DLCS) -> int:
    """The cycle's frames at 47 + 8 n bits plus worst-case stuffing (docs/wheel-protocol.md)."""
    return sum(47 + 8 * n + (34 + 8 * n - 1) // 4 for n in dlcs)


@dataclass(frozen=True)
class BenchResult:
    cycles: int
    baud: int
    protocol: int
    p50_ms: float
    p99_ms: float
    max_ms: float
    read_p50_ms: float
    limit_ms: float  # the slower wire's bytes
    failed_cycles: int
    retries: int
    timeouts: int

    @property
    def ratio(self) -> float:
        return self.p50_ms / self.limit_ms

    @property
    def holdable_hz(self) -> float:
        """A rate whose period the p99 cycle fills at most half of, leaving the rest for compute and jitter."""
        return 1e3 / (2 * self.p99_ms)

    def as_dict(self) -> dict:
        return asdict(self) | {"p50_over_limit": self.ratio, "holdable_hz": self.holdable_hz}


def bench_bus(cfg: MobetsConfig, port: str, can_spec: str, cycles: int,
              progress: Callable[[int], None] | None = None) -> BenchResult:
    interface, _, channel = can_spec.partition(":")
    hw = RobotHardware(cfg, port, interface, channel, rate_hz=cfg.loop.rate_hz)
    try:
        hw.configure()
        hw.activate()
        times, reads, failed = time_cycles(hw, cycles, progress)
        counters = hw.counters()
    finally:
        hw.close()  # every motor off, whatever ended the cycles
    return _result(cfg, cycles, times, reads, failed, counters)


def time_cycles(hw: RobotHardware, cycles: int, progress: Callable[[int], None] | None = None
                ) -> tuple[np.ndarray, np.ndarray, int]:
    """On active hardware: each cycle's time, its read's, and the cycles whose read failed."""
    times, reads = np.empty(cycles), np.empty(cycles)
    failed = 0
    zero = np.zeros(5)
    for k in range(cycles):
        t0 = time.perf_counter()
        measured = hw.read(t0, 0.0)
        reads[k] = time.perf_counter() - t0
        hw.write(t0, 0.0, zero)
        times[k] = time.perf_counter() - t0
        failed += not measured.ok
        if progress is not None and (k + 1) % 100 == 0:
            progress(k + 1)
    return times, reads, failed


def _result(cfg: MobetsConfig, cycles: int, times: np.ndarray, reads: np.ndarray, failed: int,
            counters: dict) -> BenchResult:
    bus = cfg.dynamixel
    _, dxl_bytes = dxl_cycle_bytes(bus.protocol, len(bus.ids))
    limit_s = max(dxl_bytes * BITS_PER_BYTE / bus.baud, can_cycle_bits() / cfg.can.bitrate)
    ms = lambda a, q: float(np.percentile(a, q) * 1e3)  # noqa: E731
    return BenchResult(cycles, bus.baud, bus.protocol, ms(times, 50), ms(times, 99), float(times.max() * 1e3),
                       ms(reads, 50), limit_s * 1e3, failed, counters.get("retries", 0), counters.get("timeouts", 0))


def describe(r: BenchResult) -> list[str]:
    return [f"bus cycle ({r.cycles} cycles, Protocol {r.protocol}.0 at {r.baud} bps): p50 {r.p50_ms:.2f} ms, "
            f"p99 {r.p99_ms:.2f} ms, max {r.max_ms:.2f} ms; read p50 {r.read_p50_ms:.2f} ms",
            f"bytes-on-wire limit {r.limit_ms:.2f} ms: p50 is {r.ratio:.1f} x the limit",
            f"failed cycles {r.failed_cycles}, retries {r.retries}, timeouts {r.timeouts}",
            f"a loop can hold about {r.holdable_hz:.0f} Hz on this link (the p99 cycle in half its period)"]
