"""The "true robot": the reduced dynamics with the scenario's uncertainty, integrated.

It is the physics behind the emulated devices and behind `mobets simulate`. Torques are
held over each advance (a zero-order hold, as a motor driver holds its setpoint) and the
state is integrated with classical RK4 in equal substeps no longer than max_step, so the
plant can be advanced by any dt: one control period in lock-step, or whatever time the
monotonic clock says has passed.

Besides the state it reports the true total disturbance f of eq. (11),
f = theta_dd - D(theta) tau_bar with D = M_bar_k^-1 the nominal inertia, averaged over the
last advance, for judging an observer's estimate.
"""

from __future__ import annotations

import math

import numpy as np

from mobets.config import ScenarioConfig, SineDisturbance, StepDisturbance
from mobets.model.dynamics import ReducedDynamics
from mobets.model.multibody import MobileManipulator, integrate_platform

N = 5


class ExternalTorque:
    """tau_ext(t) on each joint: the sum of the scenario's steps and sinusoids."""

    def __init__(self, terms: tuple[StepDisturbance | SineDisturbance, ...]):
        self.terms = [(t, np.array(t.amplitude_nm)) for t in terms]

    def __call__(self, t: float) -> np.ndarray:
        total = np.zeros(N)
        for term, amp in self.terms:
            if not term.start_s <= t < term.stop_s:
                continue
            if isinstance(term, StepDisturbance):
                total += amp
            else:
                total += amp * math.sin(2 * math.pi * term.frequency_hz * (t - term.start_s) + term.phase_rad)
        return total


class Friction:
    """Smoothed Coulomb plus viscous friction per joint, opposing the joint's motion."""

    def __init__(self, coulomb: tuple[float, ...], viscous: tuple[float, ...], velocity_scale: float):
        self.coulomb, self.viscous, self.scale = np.array(coulomb), np.array(viscous), velocity_scale

    def __call__(self, theta_dot: np.ndarray) -> np.ndarray:
        return self.coulomb * np.tanh(theta_dot / self.scale) + self.viscous * theta_dot


class Plant:
    def __init__(self, true_dynamics: ReducedDynamics, nominal_dynamics: ReducedDynamics, scenario: ScenarioConfig,
                 torque_limits: np.ndarray, max_step: float):
        self.dyn = true_dynamics
        self.nominal = nominal_dynamics
        self.robot = true_dynamics.robot
        self.external = ExternalTorque(scenario.disturbance)
        fr = scenario.friction
        self.friction = Friction(fr.coulomb_nm, fr.viscous_nms_per_rad, fr.velocity_scale_rad_s)
        self.torque_limits = np.asarray(torque_limits, dtype=float)
        self.max_step = max_step
        self.t = 0.0
        self.y = np.zeros(2 * N + 3)  # [theta, theta_dot, x_v, y_v, phi_v]
        self.total_disturbance = np.zeros(N)
        self.applied_torque = np.zeros(N)
        # Extra Coulomb friction per joint, set by whoever models the motors: an unpowered
        # gearbox resists being back-driven. Smoothed over a wider band than the joint
        # friction, so that it stays within what RK4 at the substep can integrate.
        self.holding = np.zeros(N)
        self.holding_velocity_scale = 0.1

    def reset(self, theta: np.ndarray, theta_dot: np.ndarray, pose: np.ndarray, t: float = 0.0) -> None:
        self.t = t
        self.y[:N], self.y[N:2 * N], self.y[2 * N:] = theta, theta_dot, pose
        self.total_disturbance[:] = 0.0

    @property
    def theta(self) -> np.ndarray:
        return self.y[:N]

    @property
    def theta_dot(self) -> np.ndarray:
        return self.y[N:2 * N]

    @property
    def pose(self) -> np.ndarray:
        return self.y[2 * N:]

    def _derivative(self, t: float, y: np.ndarray, tau: np.ndarray) -> np.ndarray:
        theta, theta_dot = y[:N], y[N:2 * N]
        generalized = tau + self.external(t) - self.friction(theta_dot)
        if self.holding.any():
            generalized -= self.holding * np.tanh(theta_dot / self.holding_velocity_scale)
        dy = np.empty_like(y)
        dy[:N] = theta_dot
        dy[N:2 * N] = self.dyn.forward(theta, theta_dot, generalized)
        dy[2 * N:] = self.robot.platform_rates(y[2 * N + 2], theta_dot)
        return dy

    def advance(self, dt: float, tau: np.ndarray) -> None:
        """Integrate dt seconds with tau held, clipped at the actuators' limits."""
        if dt <= 0.0:
            return
        tau = np.clip(tau, -self.torque_limits, self.torque_limits)
        self.applied_torque[:] = tau
        n = max(1, math.ceil(dt / self.max_step - 1e-9))
        h = dt / n
        f_sum = np.zeros(N)
        y, t = self.y, self.t
        for _ in range(n):
            k1 = self._derivative(t, y, tau)
            f_sum += k1[N:2 * N] - np.linalg.solve(self.nominal.mass_matrix(y[:N]), tau)
            k2 = self._derivative(t + h / 2, y + h / 2 * k1, tau)
            k3 = self._derivative(t + h / 2, y + h / 2 * k2, tau)
            k4 = self._derivative(t + h, y + h * k3, tau)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += h
        self.y, self.t = y, t
        self.total_disturbance[:] = f_sum / n


def offset_start(pose_d0: np.ndarray, theta_d0: np.ndarray, offset: np.ndarray,
                 robot: MobileManipulator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta, theta_dot, pose) of a robot that starts `offset` away from theta_d(0), with its
    platform where those wheel offsets would have rolled it: a zero wheel error then means
    a zero platform error."""
    theta0 = np.asarray(theta_d0, dtype=float) + offset
    pose0 = integrate_platform(np.asarray(pose_d0, dtype=float), (offset[0], offset[1]), robot)
    return theta0, np.zeros(N), pose0
