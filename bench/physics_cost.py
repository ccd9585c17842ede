"""What the emulated robot's physics costs, in µs of CPU per ms of robot time.

    python bench/physics_cost.py [--frames N] [--seconds S]

1. The plant alone, one 1 ms frame (2 RK4 substeps of 0.5 ms) at a time, in this
   process: the compiled plant (mobets/core/plant.py) against the same equations
   stepped in Python over pinocchio's bindings (the plant as it was, kept here as the
   baseline), so that the ratio comes from one run.
2. The physics process in real time (firmware_mock/physics_process.py), on its 1 ms grid
   for S seconds, as `mobets emulate` runs it: its CPU over the frames (the frame's
   physics, the wake-up, the shared memory, the truth rows) and its lag behind the wall
   clock. The issue's bound is 50 µs of CPU per ms, 20x faster than real time.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from mobets.firmware_mock.clock import ROBOT_TIME, WATCH
from mobets.firmware_mock.physics_process import PhysicsProcess, PhysicsSpec
from mobets.core.plant import ExternalTorque, Friction, N, Plant
from mobets.firmware_mock.realtime import REALTIME_FRAME_S

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.core.model import nominal_robot, true_robot
from mobets.core.model.dynamics import ReducedDynamics


class PythonPlant:
    """The plant before it was compiled: RK4 in numpy, the dynamics through pinocchio's
    Python bindings and np.linalg.solve, per derivative."""

    def __init__(self, cfg, scenario, y0: np.ndarray):
        self.dyn = ReducedDynamics(true_robot(cfg, scenario))
        self.nominal = ReducedDynamics(nominal_robot(cfg))
        self.external = ExternalTorque(scenario.disturbance)
        fr = scenario.friction
        self.friction = Friction(fr.coulomb_nm, fr.viscous_nms_per_rad, fr.velocity_scale_rad_s)
        self.max_step = cfg.simulation.plant_max_step_s
        self.y, self.t = y0.copy(), 0.0

    def _derivative(self, t, y, tau):
        theta, theta_dot = y[:N], y[N:2 * N]
        dy = np.empty_like(y)
        dy[:N] = theta_dot
        dy[N:2 * N] = self.dyn.forward(theta, theta_dot, tau + self.external(t) - self.friction(theta_dot))
        dy[2 * N:] = self.dyn.robot.platform_rates(y[2 * N + 2], theta_dot)
        return dy

    def advance(self, dt, tau):
        n = max(1, math.ceil(dt / self.max_step - 1e-9))
        h, y, t = dt / n, self.y, self.t
        for _ in range(n):
            k1 = self._derivative(t, y, tau)
            np.linalg.solve(self.nominal.mass_matrix(y[:N]), tau)  # f's nominal response, as before
            k2 = self._derivative(t + h / 2, y + h / 2 * k1, tau)
            k3 = self._derivative(t + h / 2, y + h / 2 * k2, tau)
            k4 = self._derivative(t + h, y + h * k3, tau)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += h
        self.y, self.t = y, t


def per_frame_cpu_us(plant, frames: int) -> tuple[float, float]:
    """(CPU µs per 1 ms frame over all frames, p50 of one frame's wall µs)."""
    tau = np.array([0.1, -0.1, 0.2, 1.0, 0.3])
    plant.advance(REALTIME_FRAME_S, tau)
    samples = np.empty(frames)
    cpu0 = time.process_time()
    for k in range(frames):
        t0 = time.perf_counter()
        plant.advance(REALTIME_FRAME_S, tau)
        samples[k] = time.perf_counter() - t0
    return (time.process_time() - cpu0) / frames * 1e6, float(np.percentile(samples, 50) * 1e6)


def realtime_process(cfg, scenario, seconds: float) -> dict:
    plant = Plant.at_start(cfg, scenario)
    physics = PhysicsProcess(PhysicsSpec(cfg, scenario, plant.y.copy(), REALTIME_FRAME_S, None,
                                         fifo_priority=45)).start()
    try:
        physics.clock[WATCH] = 1.0
        physics.command(np.array([0.1, -0.1, 0.2, 1.0, 0.3]), np.zeros(N))
        t0 = physics.clock[ROBOT_TIME]
        while physics.clock[ROBOT_TIME] - t0 < seconds:
            time.sleep(0.05)
    finally:
        physics.stop()
    return physics.lag


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    cfg = load_config()
    scenario = load_scenario(scenario_path(cfg))
    compiled = Plant.at_start(cfg, scenario)
    python = PythonPlant(cfg, scenario, compiled.y.copy())
    rows = [("compiled (mobets/core/plant.py)", *per_frame_cpu_us(compiled, args.frames)),
            ("Python over pinocchio's bindings (before)", *per_frame_cpu_us(python, max(200, args.frames // 10)))]
    print("| plant, one 1 ms frame | CPU µs per ms of robot time | frame p50 µs | / real time |")
    print("|---|---|---|---|")
    for name, cpu, p50 in rows:
        print(f"| {name} | {cpu:.1f} | {p50:.1f} | {cpu / 1000:.3f} |")
    print(f"\ncompiled / before: {rows[0][1] / rows[1][1]:.3f} ({rows[1][1] / rows[0][1]:.0f}x faster)")
    lag = realtime_process(cfg, scenario, args.seconds)
    cpu_per_ms = lag["physics_cpu_s"] / lag["frames"] * 1e6
    print(f"\nthe physics process in real time, {lag['frames']} frames: {cpu_per_ms:.1f} µs of CPU per ms of "
          f"robot time (the frame, its wake-up, shared memory); lag p50 {lag['p50']:.3f} ms, p99 {lag['p99']:.3f} "
          f"ms, max {lag['max']:.3f} ms")


if __name__ == "__main__":
    main()
