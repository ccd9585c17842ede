"""The true robot's equations of motion and their RK4 integration, compiled.

One call integrates a whole advance (every substep), so the plant pays Python's price
once per advance instead of ~20 times per millisecond of robot time. The equations are
plant.py's, with the same data:

  M_bar(theta) theta_dd = tau + tau_ext(t) - friction(theta_dot) - holding(theta_dot)
                          - (C_bar theta_dot + G_bar)
  platform: x_dot = v cos(phi), y_dot = v sin(phi), phi_dot = w, [v, w] = R theta_dot[:2]

and f of eq. (11), theta_dd - M_bar_k^-1 tau with the nominal inertia M_bar_k, sampled
at each substep's start and averaged. tests/test_plant_kernel.py holds every term to its
Python definition in plant.py and the model to pinocchio.
"""

from __future__ import annotations

import math

import numpy as np

from mobets.core.model.compiled import (
    cholesky_solve,
    invalidate_cache_of,
    jit,
    reduced_terms,
    scratch_for,
)
from mobets.core.model.multibody import MobileManipulator, N

invalidate_cache_of(__file__, __name__)  # the model's kernels are compiled into this module's cache

STATE = 2 * N + 3  # y = [theta, theta_dot, x, y, phi]

PARAMETERS = np.dtype([
    ("coulomb", np.float64, N),
    ("viscous", np.float64, N),
    ("velocity_scale", np.float64),  # of the Coulomb friction's tanh
    ("holding_velocity_scale", np.float64),  # of an unpowered gearbox's
    ("torque_limit", np.float64, N),
    ("wheel_radius", np.float64),
    ("half_track", np.float64),
])

EXTERNAL = np.dtype([  # one record per disturbance term of the scenario
    ("sine", np.bool_),  # else a step
    ("amplitude", np.float64, N),
    ("start", np.float64),
    ("stop", np.float64),
    ("frequency", np.float64),
    ("phase", np.float64),
])

# The plant's per-advance vectors, in one array: [tau | holding | applied | f]
TAU, HOLDING, APPLIED, DISTURBANCE = (slice(k * N, (k + 1) * N) for k in range(4))
IO_SIZE = 4 * N


class Workspace:
    """Scratch for one plant: the models' per-joint scratch, the dense matrices, the stages."""

    def __init__(self, table: np.ndarray, nv: int):
        self.joints = scratch_for(table)
        self.dense = np.zeros((nv, nv + 2 * N))
        self.stages = np.zeros((6, STATE))  # k1..k4, the stage's state, the sum of k
        self.small = np.zeros((5, N))  # generalized force, acceleration, f sum, bias, a solve's result
        self.matrices = np.zeros((3, N, N))  # M_bar, the nominal M_bar, Cholesky scratch


@jit
def _external(external, t, i):
    total = 0.0
    for k in range(len(external)):
        term = external[k]
        if not term.start <= t < term.stop:
            continue
        if term.sine:
            total += term.amplitude[i] * math.sin(2.0 * math.pi * term.frequency * (t - term.start) + term.phase)
        else:
            total += term.amplitude[i]
    return total


@jit
def _derivative(km, ws, dense, small, M_bar, L, params, external, t, y, io, dy):
    theta, theta_dot = y[:N], y[N:2 * N]
    bias, generalized, acc = small[3], small[0], small[1]
    reduced_terms(km, ws, theta, theta_dot, M_bar, bias, dense)
    for i in range(N):
        qd = theta_dot[i]
        friction = params.coulomb[i] * math.tanh(qd / params.velocity_scale) + params.viscous[i] * qd
        holding = io[HOLDING.start + i] * math.tanh(qd / params.holding_velocity_scale)
        generalized[i] = io[APPLIED.start + i] + _external(external, t, i) - friction - holding - bias[i]
    cholesky_solve(M_bar, generalized, L, acc)
    for i in range(N):
        dy[i] = theta_dot[i]
        dy[N + i] = acc[i]
    r, l = params.wheel_radius, params.half_track
    v = r / 2.0 * (theta_dot[0] + theta_dot[1])
    w = r / (2.0 * l) * (theta_dot[0] - theta_dot[1])
    phi = y[2 * N + 2]
    dy[2 * N], dy[2 * N + 1], dy[2 * N + 2] = v * math.cos(phi), v * math.sin(phi), w


@jit
def advance(true_km, nominal_km, ws, dense, stages, small, matrices, params, external, y, io, t, dt, max_step):
    """Integrate y over dt with the torque io[TAU] held (clipped into io[APPLIED]); f's
    average over the substeps into io[DISTURBANCE]. Returns the new time. `params` is
    a one-record array."""
    params = params[0]
    for i in range(N):
        lim = params.torque_limit[i]
        io[APPLIED.start + i] = min(max(io[TAU.start + i], -lim), lim)
    n = max(1, math.ceil(dt / max_step - 1e-9))
    h = dt / n
    k1, k2, k3, k4, stage = stages[0], stages[1], stages[2], stages[3], stages[4]
    M_bar, M_nominal, L = matrices[0], matrices[1], matrices[2]
    f_sum, response = small[2], small[4]
    for i in range(N):
        f_sum[i] = 0.0
    for _ in range(n):
        _derivative(true_km, ws, dense, small, M_bar, L, params, external, t, y, io, k1)
        # f = theta_dd - M_bar_k^-1 tau at the substep's start (eq. 11)
        reduced_terms(nominal_km, ws, y[:N], y[N:2 * N], M_nominal, small[3], dense, False)
        cholesky_solve(M_nominal, io[APPLIED], L, response)
        for i in range(N):
            f_sum[i] += k1[N + i] - response[i]
        for i in range(STATE):
            stage[i] = y[i] + h / 2.0 * k1[i]
        _derivative(true_km, ws, dense, small, M_bar, L, params, external, t + h / 2.0, stage, io, k2)
        for i in range(STATE):
            stage[i] = y[i] + h / 2.0 * k2[i]
        _derivative(true_km, ws, dense, small, M_bar, L, params, external, t + h / 2.0, stage, io, k3)
        for i in range(STATE):
            stage[i] = y[i] + h * k3[i]
        _derivative(true_km, ws, dense, small, M_bar, L, params, external, t + h, stage, io, k4)
        for i in range(STATE):
            y[i] = y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        t += h
    for i in range(N):
        io[DISTURBANCE.start + i] = f_sum[i] / n
    return t


def external_terms(terms) -> np.ndarray:
    """The scenario's disturbance terms (scenario.StepDisturbance, SineDisturbance) as records."""
    table = np.zeros(len(terms), dtype=EXTERNAL)
    for rec, term in zip(table, terms):
        rec["amplitude"], rec["start"], rec["stop"] = term.amplitude_nm, term.start_s, term.stop_s
        if term.kind == "sine":
            rec["sine"], rec["frequency"], rec["phase"] = True, term.frequency_hz, term.phase_rad
    return table


def parameters(coulomb, viscous, velocity_scale: float, holding_velocity_scale: float, torque_limits,
               robot: MobileManipulator) -> np.ndarray:
    p = np.zeros(1, dtype=PARAMETERS)
    p["coulomb"], p["viscous"], p["torque_limit"] = coulomb, viscous, torque_limits
    p["velocity_scale"], p["holding_velocity_scale"] = velocity_scale, holding_velocity_scale
    p["wheel_radius"], p["half_track"] = robot.wheel_radius, robot.half_track
    return p
