"""What the loop needs from a robot: a ros2_control-like lifecycle whose read and write
never sleep, and one measurement type."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class Measurement:
    """Buffers a hardware read overwrites each tick (theta = [R, L, 1, 2, 3]).

    sampled_at says when each joint's value was taken, on the loop's clock (time.monotonic()
    in real time; the tick's time in lock-step, where time is the emulator's): the servos
    latch when the Sync Read reaches them, the wheel boards when the SYNC does."""

    theta: np.ndarray = field(default_factory=lambda: np.zeros(5))
    theta_dot: np.ndarray = field(default_factory=lambda: np.zeros(5))
    sampled_at: np.ndarray = field(default_factory=lambda: np.zeros(5))
    ok: bool = False
    error: str = ""


class Hardware(Protocol):
    def configure(self) -> list[str]:
        """Open the links, find and set up every device; return warnings worth a line."""

    def activate(self) -> Measurement:
        """Read the state, then enable torque; the first measurement."""

    def read(self, t: float, dt: float) -> Measurement:
        """This cycle's state: bounded waits only, never a sleep."""

    def write(self, t: float, dt: float, tau: np.ndarray) -> None:
        """This cycle's torques [R, L, 1, 2, 3] in N m."""

    def deactivate(self) -> list[str]:
        """Zero the torques and disable every motor, trying each even if one fails;
        return the failures."""

    def close(self) -> None: ...

    def counters(self) -> dict:
        """transactions, retries, timeouts, crc_errors."""
