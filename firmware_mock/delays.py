"""The delays lock-step plays: a real-time loop's, the same every cycle. A module of its
own, with nothing heavy behind it: the host's EmulationRequest names them without
importing the emulator."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Delays:
    """A real-time loop's delays, for lock-step to play them: each within one period."""

    read_s: float = 0.0  # the servos' state is this old at the tick
    write_s: float = 0.0  # the tick's torque acts from this long after it
    wheel_read_s: float | None = None  # the boards' state this old (None: read_s)

    @property
    def wheels_s(self) -> float:
        return self.read_s if self.wheel_read_s is None else self.wheel_read_s

    @property
    def none(self) -> bool:
        return self.read_s == self.write_s == self.wheels_s == 0.0

    def check(self, period_s: float) -> None:
        for name, value in (("read", self.read_s), ("write", self.write_s), ("wheels' read", self.wheels_s)):
            if not 0.0 <= value < period_s:
                raise ValueError(f"the {name} delay {1e3 * value:g} ms must lie in [0, {1e3 * period_s:g}) ms, "
                                 "within one period of the rate")
