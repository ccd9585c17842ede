"""`mobets simulate`: the closed loop in one process, with the true robot as the plant.

Each tick: the sensors quantize the true state, the controller computes torques from that
measurement and the reference, and the plant integrates one control period with the
torques held. Time is simulated, not waited for, so a run is exact and repeatable.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.control.law import make_controller
from mobets.core.plant import Plant, offset_start
from mobets.core.sensors import SensorModel
from mobets.loop.pose_feedback import Odometry, pose_feedback
from mobets.core.model import nominal_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.model.kinematics import Kinematics
from mobets.core.reference import Reference, end_of_run
from mobets.reference_cache import cached_reference
from mobets.timeseries import Timeseries


@dataclass(frozen=True)
class RunResult:
    timeseries: Timeseries
    exit: str  # "completed" | "interrupted"
    exit_reason: str
    wall_time_s: float


class Simulation:
    """Everything a closed-loop run needs, built once from a configuration and a scenario."""

    def __init__(self, cfg: MobetsConfig, scenario: ScenarioConfig, controller: str, duration_s: float, rate_hz: float,
                 reference: Reference | None = None):
        self.cfg, self.scenario = cfg, scenario
        self.duration_s, self.rate_hz = duration_s, rate_hz
        self.nominal = nominal_robot(cfg)
        self.reference = reference or cached_reference(cfg, self.nominal, horizon_s=duration_s)
        self.controller = make_controller(controller, cfg, ReducedDynamics(self.nominal))
        self.plant = Plant.from_config(cfg, scenario)
        self.sensors = SensorModel.from_config(cfg)
        self.kinematics = Kinematics(self.nominal)  # the true robot has the same geometry

    def run(self) -> RunResult:
        n = int(math.floor(self.duration_s * self.rate_hz + 1e-9)) + 1
        dt = 1.0 / self.rate_hz
        times = np.arange(n) * dt
        ref = self.reference.sample(times)
        plant, ctl, sensors, kin = self.plant, self.controller, self.sensors, self.kinematics
        theta0, theta_dot0, pose0 = offset_start(self.reference.initial_pose, self.reference.initial_theta,
                                                 np.array(self.cfg.initial_offset.theta_rad), self.nominal)
        plant.reset(theta0, theta_dot0, pose0)
        theta_m, theta_dot_m = sensors.measure(plant.theta, plant.theta_dot)
        ctl.reset(theta_m, theta_dot_m)
        odometry = Odometry(self.reference.initial_pose, ref.theta[0], theta_m, self.nominal)
        feedback = pose_feedback(self.cfg, self.nominal)
        ts = Timeseries.allocate(n)
        c = ts.columns
        exit, reason = "completed", end_of_run(self.duration_s, self.cfg.trajectory.duration_s)
        start = time.perf_counter()
        try:
            for k in range(n):
                theta_m, theta_dot_m = sensors.measure(plant.theta, plant.theta_dot)
                pose_hat = odometry.update(theta_m)
                theta_d, theta_d_dot = (ref.theta[k], ref.theta_dot[k]) if feedback is None else \
                    feedback.step(pose_hat, theta_m, ref.P[k], ref.theta[k], ref.theta_dot[k], dt)
                out = ctl.step(theta_m, theta_dot_m, theta_d, theta_d_dot, ref.theta_ddot[k], dt)
                ts.t[k] = times[k]
                c["theta"][k], c["theta_meas"][k], c["theta_d"][k] = plant.theta, theta_m, theta_d
                c["e1"][k], c["e2"][k], c["s"][k], c["tau"][k] = out.e1, out.e2, out.s, out.tau
                c["x3_hat"][k] = out.x3_hat
                c["P_e"][k] = kin.ee_pose(plant.pose, plant.theta)
                c["P_d"][k], c["pose"][k], c["pose_d"][k] = ref.P[k], plant.pose, ref.pose[k]
                plant.advance(dt, out.tau)
                # f over the period that starts at this tick, with this tick's torque.
                c["f"][k] = plant.total_disturbance
                ts.rows = k + 1
        except KeyboardInterrupt:
            exit, reason = "interrupted", f"interrupted at t = {ts.rows * dt:.3f} s"
        return RunResult(ts, exit, reason, time.perf_counter() - start)
