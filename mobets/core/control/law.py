"""One interface for the loop's controllers, and the two the paper compares.

A controller turns the measured state and the reference into joint torques tau_bar. The
public `step` does what every law shares (errors, the surface, the reaching law, the
nominal inertia, saturation); each law supplies its estimate of the total disturbance f
and may observe the torque it sent. No I/O, no clock: dt is passed in.

Each step exists twice. The reference (compiled=False) is built from the numpy functions
of nftsm.py and eso.py with pinocchio's model, and is the definition; the compiled one
(the default, and what the loop runs) is one numba call per step, from control/compiled.py,
~20x cheaper. tests/test_compiled_control.py holds the two together tick by tick.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.control import compiled as kernel
from mobets.core.control.eso import EsoParams, eso_step
from mobets.core.control.names import CONTROLLER_NAMES
from mobets.core.control.position import PositionEstimate
from mobets.core.control.nftsm import (
    NftsmGains,
    equivalent_acceleration,
    reaching_acceleration,
    sliding_surface,
)
from mobets.core.model.dynamics import ReducedDynamics

N = 5


@dataclass(frozen=True)
class ControlOutput:
    """Buffers a controller overwrites at every step (read them before the next one)."""

    tau: np.ndarray
    s: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    f_used: np.ndarray  # the total disturbance the law compensated
    x3_hat: np.ndarray  # the ESO's estimate; NaN for a law without one

    @classmethod
    def empty(cls) -> ControlOutput:
        return cls(*(np.zeros(N) for _ in range(5)), np.full(N, np.nan))


class Controller(ABC):
    name: ClassVar[str]
    _needs_bias: ClassVar[bool] = False  # whether f needs the nominal C theta_dot + G

    def __init__(self, gains: NftsmGains, dynamics: ReducedDynamics, torque_limits: np.ndarray | None,
                 implicit: bool = True, compiled: bool = True, count_weight: float = 1.0):
        self.gains = gains
        # 1: the law servos the raw count; below 1, a position finer than a count
        # (control/position.py) enters the error e1
        self.position = PositionEstimate(count_weight, N) if count_weight < 1.0 else None
        self._shifted_reference = np.zeros(N)
        self.implicit = implicit
        self.dynamics = dynamics
        self.torque_limits = torque_limits
        self.compiled = compiled
        # The output buffers are the rows of one block, which the compiled step fills in one argument.
        self._out_block = np.zeros((6, N))
        self._out_block[kernel.X3_HAT] = np.nan
        self.out = ControlOutput(*self._out_block)
        self._law = kernel.law_table(gains, torque_limits, implicit)
        self._hold_steps, self._held_gains = 1.0, gains
        self._buffers = kernel.StepBuffers(dynamics.robot)
        self._warm_up()

    @property
    def hold_steps(self) -> float:
        """How many steps the torque is expected to be held: 1 on time; a real-time loop
        that has lately skipped deadlines says more (loop/hold.py), and the implicit term's
        horizon grows by as much, so that a torque held that long does not overshoot."""
        return self._hold_steps

    @hold_steps.setter
    def hold_steps(self, value: float) -> None:
        # the compiled step reads the table (no allocation per tick); the reference step
        # builds its gains when it runs (_gains_held)
        self._hold_steps = value
        self._law["horizon_steps"] = self.gains.horizon_steps * value

    def _gains_held(self) -> NftsmGains:
        if self._held_gains.horizon_steps != self.gains.horizon_steps * self._hold_steps:
            self._held_gains = dataclasses.replace(self.gains, horizon_steps=self.gains.horizon_steps * self._hold_steps)
        return self._held_gains

    def _state(self) -> list[np.ndarray]:
        """The arrays a step changes (the outputs, an observer's state)."""
        return [self._out_block, *(self.position.state if self.position is not None else [])]

    def _warm_up(self) -> None:
        """Load the compiled step (from numba's cache, or compile it) when the controller
        is built, as the plant does: a first call costs ~0.3 s (a compilation, seconds),
        and a run's first tick should not pay it. The state is put back as it was."""
        if not self.compiled:
            return
        saved = [a.copy() for a in self._state()]
        zeros = np.zeros(N)
        self.reset(zeros, zeros)
        self.step(zeros, zeros, zeros, zeros, zeros, 0.002)
        for a, b in zip(self._state(), saved):
            a[:] = b

    def reset(self, theta: np.ndarray, theta_dot: np.ndarray) -> None:
        """Start from a measured state (before the first step, and after a hold), on time."""
        self.hold_steps = 1.0
        if self.position is not None:
            self.position.reset(theta, theta_dot)
        self._reset(theta, theta_dot)

    def _reset(self, theta: np.ndarray, theta_dot: np.ndarray) -> None:
        """A law's own state, started from a measured state."""

    def step(self, theta: np.ndarray, theta_dot: np.ndarray, theta_d: np.ndarray, theta_d_dot: np.ndarray,
             theta_d_ddot: np.ndarray, dt: float, fresh: bool = True) -> ControlOutput:
        """fresh=False: theta, theta_dot are the last good measurement, held after a failed
        read; an observer then predicts instead of correcting on stale data."""
        if self.position is not None:
            # e1 = p_hat - theta_d, where the steps compute theta - theta_d: the reference
            # they are given moves by the estimate's offset from the count. Everything else
            # (the model's terms, the observer's input) keeps the count.
            self.position.update(theta, theta_dot, dt, fresh)
            theta_d = np.add(theta_d, self.position.offset, out=self._shifted_reference)
        if self.compiled:
            # float and bool: a numpy scalar or an int would compile another signature.
            self._compiled_step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, float(dt), bool(fresh))
        else:
            self._reference_step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh)
        return self.out

    def _reference_step(self, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh) -> None:
        """The step as the numpy functions define it, with pinocchio's nominal model."""
        o, g = self.out, self.gains
        np.subtract(theta, theta_d, out=o.e1)
        np.subtract(theta_dot, theta_d_dot, out=o.e2)
        o.s[:] = sliding_surface(o.e1, o.e2, g)
        if self._needs_bias:
            M, bias = self.dynamics.terms(theta, theta_dot)
        else:
            M, bias = self.dynamics.mass_matrix(theta), None
        o.f_used[:] = self._total_disturbance(M, bias)
        accel = equivalent_acceleration(o.e1, o.e2, o.f_used, theta_d_ddot, self._gains_held(),
                                        dt if self.implicit else 0.0)
        accel += reaching_acceleration(o.s, g)
        tau = M @ accel  # eq. (21): D^-1 = M_bar_k
        if self.torque_limits is not None:
            np.clip(tau, -self.torque_limits, self.torque_limits, out=tau)
        o.tau[:] = tau
        self._observe(theta, M, o.tau, dt, fresh)

    def _compiled_step(self, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt: float, fresh: bool) -> None:
        """The same step in one compiled call; a law without one runs its reference."""
        self._reference_step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh)

    @abstractmethod
    def _total_disturbance(self, M: np.ndarray, bias: np.ndarray | None) -> np.ndarray:
        """f of eq. (11) as this law knows it (the reference step's)."""

    def _observe(self, theta: np.ndarray, M: np.ndarray, tau: np.ndarray, dt: float, fresh: bool) -> None:
        """See the torque that was sent (an observer's input; the reference step's)."""


class NftsmController(Controller):
    """Theorem 1, with f taken from the nominal model: f = -M_k^-1 (C_k theta_dot + G_k)."""

    name = "nftsm"
    _needs_bias = True

    def _total_disturbance(self, M, bias):
        return -np.linalg.solve(M, bias)

    def _compiled_step(self, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh):
        b = self._buffers
        kernel.nftsm_step(b.table, b.model_scratch, b.model_work, b.scratch, self._law, theta, theta_dot, theta_d,
                          theta_d_dot, theta_d_ddot, dt, self._out_block)


class EsoNftsmController(Controller):
    """Theorem 2 with eq. (35): the ESO's x3_hat in place of f (docs/paper-notes.md: not eq. 36)."""

    name = "eso-nftsm"

    def __init__(self, gains: NftsmGains, dynamics: ReducedDynamics, torque_limits: np.ndarray | None,
                 implicit: bool = True, eso: EsoParams | None = None, compiled: bool = True,
                 count_weight: float = 1.0):
        if eso is None:
            raise ValueError("eso-nftsm needs the observer's parameters")
        self.eso = eso
        self._observer = kernel.observer_table(eso)
        self.z = np.zeros((3, N))  # [z1, z2, z3], stepped in place
        super().__init__(gains, dynamics, torque_limits, implicit, compiled, count_weight)

    def _state(self):
        return [*super()._state(), self.z]

    def _reset(self, theta, theta_dot):
        # The paper leaves the observer's initial state open. Starting x3_hat at the
        # nominal model's f (rather than 0) spares the first second the whole of gravity.
        self.z[0], self.z[1] = theta, theta_dot
        if self.compiled:
            b = self._buffers
            kernel.nominal_disturbance(b.table, b.model_scratch, b.model_work, b.scratch, self.z[0], self.z[1],
                                       self.z[2])
        else:
            M, bias = self.dynamics.terms(theta, theta_dot)
            self.z[2] = -np.linalg.solve(M, bias)

    def _total_disturbance(self, M, bias):
        self.out.x3_hat[:] = self.z[2]
        return self.z[2]

    def _observe(self, theta, M, tau, dt, fresh):
        # On a held measurement, y = z1 makes the innovation zero: the observer runs on its
        # model alone until fresh data returns, instead of chasing a frozen position.
        y = theta if fresh else self.z[0]
        self.z[:] = eso_step(self.z, y, np.linalg.solve(M, tau), dt, self.eso)

    def _compiled_step(self, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh):
        b = self._buffers
        kernel.eso_nftsm_step(b.table, b.model_scratch, b.model_work, b.scratch, self._law, self._observer, theta,
                              theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh, self.z, self._out_block)


CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (NftsmController, EsoNftsmController)}
assert tuple(sorted(CONTROLLERS)) == CONTROLLER_NAMES, "names.py lists the laws by name"


def gains_from_config(cfg: MobetsConfig) -> NftsmGains:
    c = cfg.controller
    return NftsmGains(c.sigma1, c.sigma2, np.array(c.k1), np.array(c.k2), np.array(c.k3), np.array(c.k4), c.boundary_layer,
                      c.implicit_horizon_steps)


def make_controller(name: str, cfg: MobetsConfig, dynamics: ReducedDynamics, compiled: bool = True) -> Controller:
    """The controller called `name`, built from the configuration and the nominal model.
    compiled=False: the numpy reference step (tests and benchmarks; 20x slower)."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller '{name}'; choose one of: {', '.join(CONTROLLERS)}") from None
    limits = np.array(cfg.joint_torque_limits) if cfg.controller.saturate else None
    gains = gains_from_config(cfg)
    implicit = cfg.controller.discretization == "implicit"
    weight = cfg.controller.count_weight
    if cls is EsoNftsmController:
        e = cfg.eso
        return cls(gains, dynamics, limits, implicit, EsoParams.from_bandwidth(e.w0, e.alpha1, e.alpha2, e.delta),
                   compiled=compiled, count_weight=weight)
    return cls(gains, dynamics, limits, implicit, compiled=compiled, count_weight=weight)
