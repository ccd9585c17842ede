"""The host's watch on an emulated robot in real time: its lag behind the wall clock.

A run against an emulator that fell behind is no longer a real-time test (the robot moves
in slow motion while the reference runs on), so `mobets run --emulate` watches, from the
moment the loop starts controlling to its end, the age of the state the emulated devices
answered with (firmware_mock/clock.py: behind the wall time the request reached them), and
stops the run once it passes `emulator.max_lag_ms`. The physics' own lag per frame stays
in the figures: on a VM that stalls every process it passes the bound while no device
looks (the physics catches up first), and a verdict on it ended nearly every run there.
"""

from __future__ import annotations

import math

import numpy as np

from mobets.firmware_mock.clock import PEAK, WATCH, ClockBlock

WATCHING, DONE = 1.0, 2.0  # values of the block's WATCH slot


class EmulatorWatch:
    def __init__(self, clock_name: str, max_lag_ms: float, foreign: bool = True):
        self.block = ClockBlock.attach(clock_name, foreign)  # foreign: not the emulator's own process
        self.max_lag_s = max_lag_ms / 1000.0
        self.breach: tuple[float, float] | None = None  # (sample age s, the loop's t) when first past the bound

    def arm(self) -> None:
        """Control starts: the lag counts from the physics' next frame."""
        self.block[WATCH] = WATCHING

    def end(self) -> None:
        """Control is over: what the physics does while the run winds down does not count."""
        self.block[WATCH] = DONE

    def check(self, t: float) -> bool:
        """Whether a sample's age has passed the bound (the first time, noted at the loop's time t)."""
        if self.breach is None and self.block[WATCH] == WATCHING:
            age = self.block.sample_age_max()
            if age > self.max_lag_s:
                self.breach = (age, t)
        return self.breach is not None

    def message(self, figures: dict | None) -> str:
        """The one line for stderr and metrics.json's exit_reason."""
        lag_s, t = self.breach if self.breach is not None else (_sample_age_ms(figures) / 1e3, math.nan)
        return fell_behind(lag_s, f" at t = {t:.2f} s" if math.isfinite(t) else "", self.max_lag_s,
                           "; the run is no longer real time; try a lower --rate, --lockstep, or fewer programs running")

    def exceeded(self, figures: dict | None) -> bool:
        """After the run: whether the lag passed its bound while the loop controlled (the
        figures over that window, where there are any; else what the watch saw)."""
        if figures is not None and math.isfinite(_sample_age_ms(figures)):
            return _sample_age_ms(figures) > 1e3 * self.max_lag_s
        return self.breach is not None

    def close(self) -> None:
        self.block.close()


def fell_behind(lag_s: float, at: str, bound_s: float, then: str) -> str:
    """The line that says the emulated robot fell behind, and what follows from it."""
    return (f"the emulated robot fell {1e3 * lag_s:.1f} ms behind the wall clock{at}: its devices answered "
            f"from a frame that old (emulator.max_lag_ms = {1e3 * bound_s:g}){then}")


def _sample_age_ms(figures: dict | None) -> float:
    return float((figures or {}).get("sample_age_max", math.nan))


class StandaloneWatch:
    """`mobets emulate` serving a host of its own (`run --port` on its ptys): the same
    watch, armed by the emulator itself from the host's first control cycle to the moment
    the host has switched every motor off, so that the emulator can say when it fell
    behind (once, on stderr) and put the figures in its --status file."""

    def __init__(self, emulator, max_lag_ms: float):
        handles = emulator.clock_handles()
        self.emulator = emulator
        self.watch = EmulatorWatch(handles["clock"], max_lag_ms, foreign=False) if "clock" in handles else None
        self.state = "waiting"  # -> "watching" -> "done"
        self.peak_ms: float | None = None  # the physics' largest lag per frame
        self.sample_age_ms: float | None = None
        # A host's first goal write (the control origin) may come before its torque enable:
        # its run is over when every motor is off after one was on, not at once.
        self._torque_seen = False

    def poll(self) -> str | None:
        """Called now and then; a warning line the first time the bound is passed."""
        if self.watch is None or self.state == "done":
            return None
        robot = self.emulator.robot
        if self.state == "waiting" and robot.control_origin is not None:
            self.watch.arm()
            self.state = "watching"
        elif self.state == "watching":
            self.peak_ms = 1e3 * self.watch.block[PEAK]
            self.sample_age_ms = 1e3 * self.watch.block.sample_age_max()
            on = any(self.emulator.torque_states().values())
            self._torque_seen = self._torque_seen or on
            if self._torque_seen and not on:
                self.watch.end()  # the host let go: its run is over
                self.state = "done"
            elif self.watch.breach is None and self.watch.check(robot.t - robot.control_origin):
                lag_s, t = self.watch.breach
                return fell_behind(lag_s, f" at t = {t:.2f} s of control", self.watch.max_lag_s,
                                   ": the host's run is no real-time test from here; fewer programs running, "
                                   "or a lower --rate")
        return None

    def status(self) -> dict:
        """For the --status file: the oldest state a device answered with while the host
        controlled, the physics' largest lag, and the bound."""
        if self.watch is None:
            return {}
        return {"lag_over_control_max_ms": self.sample_age_ms, "physics_lag_over_control_max_ms": self.peak_ms,
                "max_lag_ms": 1e3 * self.watch.max_lag_s, "lag_bound_passed": self.watch.breach is not None}

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()


def lag_over_control(figures: dict | None, truth: dict[str, np.ndarray] | None, first_mono: float,
                     last_mono: float) -> dict | None:
    """The lag figures over the frames the physics published while the loop controlled
    (its first tick to its last), exact, from the truth's per-frame stamps: the physics'
    own histogram also counts the frames of the deactivation and of the emulator's stop,
    which carry no control. Without the truth (or its origin), the physics' figures."""
    if figures is None or truth is None or not math.isfinite(figures.get("origin_mono", math.nan)):
        return figures
    mono, t = truth["mono"][1:], truth["t"][1:]  # row 0 is the emulator's start row
    inside = (mono >= first_mono) & (mono <= last_mono)
    if not inside.any():
        return figures
    lag_ms = 1e3 * (mono[inside] - figures["origin_mono"] - t[inside])
    return {**figures, "p50": float(np.percentile(lag_ms, 50)), "p99": float(np.percentile(lag_ms, 99)),
            "max": float(lag_ms.max()), "frames": int(inside.sum())}
