"""The "true robot": the reduced dynamics with the scenario's uncertainty, integrated.

It is the physics behind the emulated devices and behind `mobets simulate`. Torques are
held over each advance (a zero-order hold, as a motor driver holds its setpoint) and the
state is integrated with classical RK4 in equal substeps no longer than max_step, so the
plant can be advanced by any dt: one control period in lock-step, or whatever time the
monotonic clock says has passed. The integration is compiled (integrator.py): the robot
has to keep the wall clock on two shared cores beside the loop that controls it.

Besides the state it reports the true total disturbance f of eq. (11),
f = theta_dd - D(theta) tau_bar with D = M_bar_k^-1 the nominal inertia, averaged over the
last advance, for judging an observer's estimate.
"""

from __future__ import annotations

import math

import numpy as np
from mobets.core import integrator

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig, SineDisturbance, StepDisturbance
from mobets.core.model import nominal_robot, true_robot
from mobets.core.model.compiled import kernel_model
from mobets.core.model.multibody import MobileManipulator, integrate_platform
from mobets.core.reference import start_of_path

N = 5
# One frame of the true robot, as the physics process publishes it (physics_process.py):
# robot time, the state y = [theta, theta_dot, pose], the total disturbance f, and the
# torques and the holding friction applied over the frame (what a device integrating ahead
# of it holds: each device process knows only its own bus's).
FRAME_SIZE = 1 + integrator.STATE + 3 * N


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
    """The true robot, integrated by the compiled RK4 of integrator.py.

    ExternalTorque and Friction above are the definitions the compiled equations follow
    (and what the tests hold them to); the plant hands their data to the kernel."""

    def __init__(self, true_robot: MobileManipulator, nominal_robot: MobileManipulator, scenario: ScenarioConfig,
                 torque_limits: np.ndarray, max_step: float):
        self.robot = true_robot
        self._made = (true_robot, nominal_robot, scenario, torque_limits, max_step)  # for twin()
        self.external = ExternalTorque(scenario.disturbance)
        fr = scenario.friction
        self.friction = Friction(fr.coulomb_nm, fr.viscous_nms_per_rad, fr.velocity_scale_rad_s)
        self.torque_limits = np.asarray(torque_limits, dtype=float)
        self.max_step = max_step
        self.t = 0.0
        self._y = np.zeros(integrator.STATE)  # [theta, theta_dot, x_v, y_v, phi_v]
        self._io = np.zeros(integrator.IO_SIZE)
        self.applied_torque = self._io[integrator.APPLIED]
        self.total_disturbance = self._io[integrator.DISTURBANCE]
        # Extra Coulomb friction per joint, set by whoever models the motors: an unpowered
        # gearbox resists being back-driven. Smoothed over a wider band than the joint
        # friction, so that it stays within what RK4 at the substep can integrate.
        self.holding = self._io[integrator.HOLDING]
        self._true, self._nominal = kernel_model(true_robot), kernel_model(nominal_robot)
        ws = integrator.Workspace(self._true, true_robot.model.nv)
        self._params = integrator.parameters(fr.coulomb_nm, fr.viscous_nms_per_rad, fr.velocity_scale_rad_s,
                                             0.1, self.torque_limits, true_robot)
        # the kernel's arrays, in its order, looked up once: a frame's call is then ~3 µs
        self._arrays = (self._true, self._nominal, ws.joints, ws.dense, ws.stages, ws.small, ws.matrices,
                        self._params, integrator.external_terms(scenario.disturbance), self._y, self._io)
        self._tau = self._io[integrator.TAU]
        self._warm_up()

    @property
    def holding_velocity_scale(self) -> float:
        return float(self._params["holding_velocity_scale"][0])

    @holding_velocity_scale.setter
    def holding_velocity_scale(self, value: float) -> None:
        self._params["holding_velocity_scale"] = value

    @classmethod
    def from_config(cls, cfg: MobetsConfig, scenario: ScenarioConfig, max_step: float | None = None) -> Plant:
        """The scenario's true robot against the configuration's nominal one."""
        return cls(true_robot(cfg, scenario), nominal_robot(cfg), scenario, np.array(cfg.joint_torque_limits),
                   cfg.simulation.plant_max_step_s if max_step is None else max_step)

    @classmethod
    def at_start(cls, cfg: MobetsConfig, scenario: ScenarioConfig) -> Plant:
        """The true robot at the scenario's start: `initial_offset` away from the path's start."""
        nominal = nominal_robot(cfg)
        plant = cls.from_config(cfg, scenario)
        pose_d0, theta_d0 = start_of_path(cfg, nominal)
        plant.reset(*offset_start(pose_d0, theta_d0, np.array(cfg.initial_offset.theta_rad), nominal))
        return plant

    def twin(self) -> Plant:
        """A plant of the same robot and scenario with a state of its own (to integrate
        ahead of this one); its holding friction is its own too, zero until set."""
        return Plant(*self._made)

    def to_frame(self, t: float, out: np.ndarray) -> None:
        """Write the frame (FRAME_SIZE) at robot time t into out."""
        s = 1 + integrator.STATE
        out[0], out[1:s], out[s:s + N] = t, self._y, self.total_disturbance
        out[s + N:s + 2 * N], out[s + 2 * N:] = self.applied_torque, self.holding

    @staticmethod
    def frame_state(frame: np.ndarray) -> tuple[float, np.ndarray]:
        """A frame's robot time and state (a copy), without taking it in."""
        return float(frame[0]), frame[1:1 + integrator.STATE].copy()

    @staticmethod
    def frame_holding(frame: np.ndarray) -> np.ndarray:
        """The holding friction a frame was integrated with, per joint (a view)."""
        return frame[1 + integrator.STATE + 2 * N:]

    def load_frame(self, frame: np.ndarray) -> float:
        """Take a frame's state, disturbance and applied torques; returns its robot time. Not
        its holding friction: that is the devices' to set (load_torques), bus by bus."""
        s = 1 + integrator.STATE
        self.t = t = float(frame[0])
        self._y[:] = frame[1:s]
        self.total_disturbance[:] = frame[s:s + N]
        self.applied_torque[:] = frame[s + N:s + 2 * N]
        return t

    def reset(self, theta: np.ndarray, theta_dot: np.ndarray, pose: np.ndarray, t: float = 0.0) -> None:
        self.t = t
        self._y[:N], self._y[N:2 * N], self._y[2 * N:] = theta, theta_dot, pose
        self.total_disturbance[:] = 0.0

    @property
    def y(self) -> np.ndarray:
        """The state, updated in place by every advance."""
        return self._y

    @y.setter
    def y(self, value: np.ndarray) -> None:
        self._y[:] = value

    @property
    def theta(self) -> np.ndarray:
        return self._y[:N]

    @property
    def theta_dot(self) -> np.ndarray:
        return self._y[N:2 * N]

    @property
    def pose(self) -> np.ndarray:
        return self._y[2 * N:]

    def _warm_up(self) -> None:
        """Load the compiled integrator (from numba's cache, or compile it) when the plant
        is built: a first call costs ~0.3 s (a compilation, a minute), and neither a
        real-time frame nor a run's first tick should pay it."""
        saved = self._y.copy(), self._io.copy(), self.t
        self.advance(self.max_step, np.zeros(N))
        self._y[:], self._io[:], self.t = saved

    def advance(self, dt: float, tau: np.ndarray) -> None:
        """Integrate dt seconds with tau held, clipped at the actuators' limits."""
        if dt <= 0.0:
            return
        self._tau[:] = tau
        self.t = integrator.advance(*self._arrays, self.t, dt, self.max_step)


def offset_start(pose_d0: np.ndarray, theta_d0: np.ndarray, offset: np.ndarray,
                 robot: MobileManipulator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta, theta_dot, pose) of a robot that starts `offset` away from theta_d(0), with its
    platform where those wheel offsets would have rolled it: a zero wheel error then means
    a zero platform error."""
    theta0 = np.asarray(theta_d0, dtype=float) + offset
    pose0 = integrate_platform(np.asarray(pose_d0, dtype=float), (offset[0], offset[1]), robot)
    return theta0, np.zeros(N), pose0
