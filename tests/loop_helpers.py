"""Shared helpers for the control loop's tests.

PlantHardware: the loop's Hardware protocol, honestly, on top of the true robot's plant
(firmware_mock.plant.Plant) and the sensors' quantization (firmware_mock.sensors), as
`mobets simulate` couples them: read() quantizes the plant's state, write() holds the
torques over one period and advances the plant by dt (what `Simulation.run` does after
each step). Torques reach the plant only on motors whose torque is enabled, as on the
emulator's devices. Faults are switched on by the test: reads that fail for the next N
calls (the measurement's buffers are then filled with NaN, so a loop that used them
instead of holding the last good state would show it), and exceptions raised from a
given read or write call.

ring_child: the other end of a TelemetryRing, for a spawned process.
"""

from __future__ import annotations

import math
import time
from collections import Counter

import numpy as np
from mobets.core.plant import Plant
from mobets.core.sensors import SensorModel

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.loop.hardware import Measurement
from mobets.telemetry.ring import TelemetryRing

MOTORS = ("wheel_R", "wheel_L", "servo_1", "servo_2", "servo_3")


class PlantHardware:
    def __init__(self, cfg: MobetsConfig, scenario: ScenarioConfig, *, fail_error: str = "servo(s) 2 did not answer"):
        self.plant = Plant.at_start(cfg, scenario)
        self.sensors = SensorModel.from_config(cfg)
        self.torque_on = dict.fromkeys(MOTORS, False)
        self.m = Measurement()
        self.calls: Counter[str] = Counter()
        self.log: list[tuple[str, float]] = []  # (call, t): the order of reads and writes
        self.true_theta: list[np.ndarray] = []  # the plant's state at each read
        self.true_pose: list[np.ndarray] = []  # and its platform's pose (x, y, phi)
        self.applied: list[np.ndarray] = []  # the torque each write held over its period
        # faults, switched by the test
        self.fail_reads_from: int | None = None  # read call index (0: the first cycle read) ...
        self.fail_reads_count = 0  # ... and how many reads from there fail
        self.fail_reads_at: set[int] = set()  # and these read call indices as well
        self.fail_sleep_s = 0.0  # a failing read takes this long (a timeout, in wall time)
        self.fail_error = fail_error
        self.raise_on_read: dict[int, BaseException] = {}  # read call index -> raised there
        self.slow_reads: dict[int, float] = {}  # read call index -> a good read that takes this long (s)
        self.raise_on_write: dict[int, BaseException] = {}
        self.raise_on_activate: BaseException | None = None
        self.deactivate_refuses: tuple[str, ...] = ()  # motors whose disable "fails" (but they still go off)
        self.deactivate_raises: BaseException | None = None  # deactivate itself blows up, after switching off

    # -- the Hardware protocol ----------------------------------------------------------------
    def configure(self) -> list[str]:
        self.calls["configure"] += 1
        return []

    def _measure(self) -> Measurement:
        m = self.m
        m.theta[:], m.theta_dot[:] = self.sensors.measure(self.plant.theta, self.plant.theta_dot)
        m.sampled_at[:] = time.monotonic()  # the plant's state is now's (the loop ignores it in lock-step)
        m.ok, m.error = True, ""
        return m

    def activate(self) -> Measurement:
        self.calls["activate"] += 1
        if self.raise_on_activate is not None:
            raise self.raise_on_activate
        m = self._measure()
        for k in self.torque_on:
            self.torque_on[k] = True
        return m

    def read(self, t: float, dt: float) -> Measurement:
        i = self.calls["read"]
        self.calls["read"] += 1
        self.log.append(("read", t))
        if i in self.raise_on_read:
            raise self.raise_on_read[i]
        self.true_theta.append(self.plant.theta.copy())
        self.true_pose.append(self.plant.pose.copy())
        if i in self.slow_reads:
            time.sleep(self.slow_reads[i])
        window = self.fail_reads_from is not None and self.fail_reads_from <= i < self.fail_reads_from + self.fail_reads_count
        if window or i in self.fail_reads_at:
            if self.fail_sleep_s:
                time.sleep(self.fail_sleep_s)
            m = self.m
            m.theta[:] = math.nan
            m.theta_dot[:] = math.nan
            m.ok, m.error = False, self.fail_error
            return m
        return self._measure()

    def write(self, t: float, dt: float, tau: np.ndarray) -> None:
        i = self.calls["write"]
        self.calls["write"] += 1
        self.log.append(("write", t))
        if i in self.raise_on_write:
            raise self.raise_on_write[i]
        on = np.array([self.torque_on[k] for k in MOTORS], dtype=float)
        applied = np.asarray(tau, dtype=float) * on
        self.applied.append(applied.copy())
        self.plant.advance(dt, applied)

    def deactivate(self) -> list[str]:
        self.calls["deactivate"] += 1
        errors = []
        for k in self.torque_on:
            self.torque_on[k] = False  # it goes off, even when its confirmation fails
            if k in self.deactivate_refuses:
                errors.append(f"{k}: torque off not confirmed")
        if self.deactivate_raises is not None:
            raise self.deactivate_raises
        return errors

    def close(self) -> None:
        self.calls["close"] += 1

    def counters(self) -> dict:
        return {"transactions": self.calls["read"] + self.calls["write"], "retries": 0, "timeouts": 0,
                "crc_errors": 0}

    # -- for the tests ------------------------------------------------------------------------
    @property
    def any_torque_on(self) -> bool:
        return any(self.torque_on.values())


class SpyController:
    """A controller passed through, recording what the loop gave it."""

    def __init__(self, inner):
        self.inner = inner
        self.fresh: list[bool] = []
        self.theta: list[np.ndarray] = []
        self.dt: list[float] = []

    def reset(self, theta, theta_dot):
        return self.inner.reset(theta, theta_dot)

    def step(self, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh=True):
        self.fresh.append(bool(fresh))
        self.theta.append(np.array(theta, dtype=float))
        self.dt.append(float(dt))
        return self.inner.step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh=fresh)


def ring_child(name: str, capacity: int, width: int, conn, push_back: int) -> None:
    """Attach to a ring by name, pop what is there, send it back, then push `push_back` rows."""
    ring = TelemetryRing.attach(name, capacity, width)
    try:
        got = ring.pop()
        conn.send((got.tolist(), ring.dropped))
        for i in range(push_back):
            ring.push(np.full(width, 1000.0 + i))
        conn.send("pushed")
    finally:
        ring.close()
        conn.close()
