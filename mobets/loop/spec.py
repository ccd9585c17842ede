"""What the control loop's process is asked: its spec, and the links it opens."""

from __future__ import annotations

from dataclasses import dataclass

from mobets.core.config import MobetsConfig


@dataclass(frozen=True)
class Links:
    """Where the loop finds the robot: the servos' port (a transport URL), the wheel
    boards' CAN interface and channel."""

    dynamixel_url: str
    can_interface: str
    can_channel: str


@dataclass(frozen=True)
class LoopSpec:
    """Everything the child needs but the links, picklable. The links come later, over
    LoopHandle.connect: the child builds its imports, reference and controller while an
    emulator is still starting and saying its ports."""

    cfg: MobetsConfig
    controller: str
    duration_s: float
    rate_hz: float
    lockstep: bool
    ring_name: str
    ring_capacity: int
    cpu: int | None = None
    delays_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # lock-step: servos' read, write, wheels' read
