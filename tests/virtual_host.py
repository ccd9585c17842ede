"""The control loop in virtual wall time, on a host that stalls on cue.

A real-time run on this VM is at the mercy of its scheduler: one vCPU preempted for a
millisecond or three at a time, the loop late or whole periods skipped, and no two runs
alike. This rig gives the loop (ControlLoop itself, on a LoopClock) a virtual wall clock
and a robot whose plant moves on that clock while the host is frozen, so that a stall is
reproduced exactly and its effect on the control is a deterministic figure.

VirtualClock: the host's time. Whatever the host does (a sleep, a bus transaction, a
look at the clock) advances it; an advance that ends inside a frozen interval ends where
the interval does, as a preempted process resumes.

VirtualRobot: the loop's Hardware protocol on the true robot's plant and the sensors'
rounding. A read costs `read_s` of the host's time and samples the robot `sample_s` into
it (when the request reaches the devices); a write costs `write_s`, and its torque acts
`effect_s` into it. Between events the plant integrates under the torque in force: the
robot keeps moving through the host's stalls, as a real one does.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.model import nominal_robot
from mobets.core.model.kinematics import Kinematics
from mobets.core.plant import Plant
from mobets.core.sensors import SensorModel
from mobets.loop.child import loop_parts, make_loop
from mobets.loop.hardware import Measurement
from mobets.loop.rows import WIDTH
from mobets.loop.schedule import LoopClock
from mobets.loop.spec import LoopSpec
from mobets.metrics import run_metrics
from mobets.run.results import timeseries
from mobets.telemetry.ring import TelemetryRing

LOOK_S = 1e-6  # what a look at the clock costs: a spin before a deadline ends


class VirtualClock:
    def __init__(self, frozen: list[tuple[float, float]], origin: float = 100.0):
        self.origin = self.now = origin
        self._starts = [a + origin for a, _ in sorted(frozen)]
        self._ends = [b + origin for _, b in sorted(frozen)]

    def run(self, seconds: float) -> None:
        """The host spends `seconds`; if that ends inside a frozen interval, it resumes at its end."""
        self.now += seconds
        i = bisect.bisect_right(self._starts, self.now) - 1
        if i >= 0 and self.now < self._ends[i]:
            self.now = self._ends[i]

    def monotonic(self) -> float:
        self.run(LOOK_S)
        return self.now

    def loop_clock(self) -> LoopClock:
        return LoopClock(monotonic=self.monotonic, perf_counter=self.monotonic, sleep=self.run)


def preemptions(start_s: float, end_s: float, rng: np.random.Generator, frozen_s=(1e-3, 3.8e-3),
                running_s=(1e-3, 4e-3)) -> list[tuple[float, float]]:
    """Frozen intervals from start_s to end_s (from the loop's start): a host preempted for
    1-3.8 ms at a time with 1-4 ms between, as measured of this VM's worst minutes."""
    out, t = [], start_s
    while t < end_s:
        d = rng.uniform(*frozen_s)
        out.append((t, t + d))
        t += d + rng.uniform(*running_s)
    return out


@dataclass(frozen=True)
class BusTiming:
    read_s: float = 2.0e-3  # the Sync Read and the SYNC, request to the last reply
    sample_s: float = 0.5e-3  # the request reaching the devices
    compute_s: float = 0.4e-3  # the law and the pose feedback, before the write
    write_s: float = 0.8e-3  # the Sync Write and the boards' frames
    effect_s: float = 0.5e-3  # the write reaching the devices


class VirtualRobot:
    def __init__(self, cfg: MobetsConfig, scenario: ScenarioConfig, clock: VirtualClock,
                 timing: BusTiming = BusTiming()):
        self.plant = Plant.at_start(cfg, scenario)
        self.sensors = SensorModel.from_config(cfg)
        self.clock, self.timing = clock, timing
        self.m = Measurement()
        self.tau = np.zeros(5)
        self.pending: list[tuple[float, np.ndarray]] = []  # (when it acts, torque), in order
        self.t = clock.now  # the plant's time on the host's clock
        self.truth: list[np.ndarray] = []  # [time, theta, pose, f] at each sample

    def _advance_to(self, t: float) -> None:
        while self.pending and self.pending[0][0] <= t:
            at, tau = self.pending.pop(0)
            self.plant.advance(at - self.t, self.tau)
            self.t, self.tau = at, tau
        self.plant.advance(t - self.t, self.tau)
        self.t = t

    def _sample(self, at: float) -> Measurement:
        self._advance_to(at)
        m, p = self.m, self.plant
        m.theta[:], m.theta_dot[:] = self.sensors.measure(p.theta, p.theta_dot)
        m.sampled_at[:] = at
        m.ok, m.error = True, ""
        self.truth.append(np.concatenate([[at], p.theta, p.pose, p.total_disturbance]))
        return m

    # -- the Hardware protocol ----------------------------------------------------------------
    def configure(self) -> list[str]:
        return []

    def activate(self) -> Measurement:
        return self._sample(self.clock.now)

    def read(self, t: float, dt: float) -> Measurement:
        m = self._sample(self.clock.now + self.timing.sample_s)
        self.clock.run(self.timing.read_s)
        return m

    def write(self, t: float, dt: float, tau: np.ndarray) -> None:
        self.clock.run(self.timing.compute_s)
        self.pending.append((self.clock.now + self.timing.effect_s, np.array(tau, dtype=float)))
        self.clock.run(self.timing.write_s)

    def deactivate(self) -> list[str]:
        self.pending.append((self.clock.now, np.zeros(5)))
        return []

    def close(self) -> None:
        pass

    def counters(self) -> dict:
        return {}

    def truth_table(self) -> dict[str, np.ndarray]:
        """The samples' true state as the emulator's truth file has it (its clock the host's)."""
        a = np.array(self.truth)
        table = {"t": a[:, 0], "mono": a[:, 0]}
        for i, j in enumerate(("R", "L", "1", "2", "3")):
            table[f"theta_{j}"], table[f"f_{j}"] = a[:, 1 + i], a[:, 9 + i]
        for i, name in enumerate(("pose_x", "pose_y", "pose_phi")):
            table[name] = a[:, 6 + i]
        return table


class NoStop:
    value = 0  # the parent's stop request, never made here


@dataclass
class VirtualRun:
    result: object  # LoopResult
    rows: np.ndarray
    metrics: dict  # run_metrics of the path's ticks, against the true state at each deadline
    t: np.ndarray  # the path's ticks' times
    ee_mm: np.ndarray  # the true end effector's distance from the path at each, mm

    def ee_between(self, start_s: float, end_s: float) -> tuple[float, float]:
        """The true end-effector error's RMS and max over [start_s, end_s), mm."""
        e = self.ee_mm[(self.t >= start_s) & (self.t < end_s)]
        return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def run_virtual(cfg: MobetsConfig, scenario: ScenarioConfig, controller: str, frozen: list[tuple[float, float]],
                rate_hz: float = 250.0, duration_s: float = 6.0) -> VirtualRun:
    """One real-time run of the loop on a virtual host frozen over `frozen` (seconds from
    the loop's start), and its tracking from the robot's true state."""
    clock = VirtualClock(frozen)
    ring = TelemetryRing.create(int(rate_hz * (duration_s + 10)), WIDTH)
    try:
        spec = LoopSpec(cfg, controller, duration_s, rate_hz, False, ring.name, ring.capacity)
        robot = VirtualRobot(cfg, scenario, clock)
        result = make_loop(spec, loop_parts(spec), robot, ring, NoStop(), clock=clock.loop_clock()).run()
        rows = ring.pop()
    finally:
        ring.close()
    on_path = rows[rows[:, 0] >= 0]
    ts = timeseries(on_path, robot.truth_table(), False, Kinematics(nominal_robot(cfg)))
    ee_mm = 1e3 * np.linalg.norm(ts["P_e"][:, :3] - ts["P_d"][:, :3], axis=1)
    return VirtualRun(result, rows, run_metrics(ts, cfg.metrics.convergence_threshold_mm), ts.time.copy(), ee_mm)
