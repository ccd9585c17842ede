"""The control step compiled: one numba function per law, from the measured state to the
torque and the observer's next state.

Why: the numpy step is some forty numpy calls on 5-vectors plus two pinocchio binding
calls, each a few µs of dispatch for nanoseconds of arithmetic: 60-150 µs a step, too
much for a 2 ms period on two cores shared with the emulator. Compiled, the whole step is
one call of a few µs, nominal model included (mobets/core/model/compiled.py).

nftsm.py and eso.py stay the definitions. Every function here mirrors one there,
elementwise and in the same order of operations, so that the two agree to rounding (the
only differences: pinocchio's M_bar against the compiled CRBA, LU against Cholesky for
M^-1, and the order of the sums in M_bar accel); tests/test_compiled_control.py holds each
function to its definition and the whole step to the numpy step (compiled=False).

Parameters travel as one-record arrays (LAW, OBSERVER) and outputs as one (6, N) block
whose rows are the ControlOutput buffers: numba takes each as one argument, and every
call has the same types, so each function compiles once (and is cached). numba's cache
is keyed on this file alone: invalidate_cache_of (mobets/core/model/compiled.py) drops it at
import when the model's kernels have changed since.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mobets.core.control.eso import EsoParams
from mobets.core.control.nftsm import NEWTON_STEPS, NftsmGains
from mobets.core.model.compiled import (
    cholesky_solve,
    invalidate_cache_of,
    kernel_model,
    reduced_terms,
    scratch_for,
)
from mobets.core.model.multibody import MobileManipulator, N

invalidate_cache_of(__file__, __name__)  # the model's kernels are compiled into this module's cache

# error_model="numpy": a division by zero gives inf or NaN, as in the numpy definitions,
# instead of raising ZeroDivisionError; no fastmath, which would reorder the arithmetic.
jit = numba.njit(cache=True, nogil=True, error_model="numpy")

LAW = np.dtype([  # NftsmGains, the discretization and the saturation
    ("sigma1", np.float64),
    ("sigma2", np.float64),
    ("k1", np.float64, N),
    ("k2", np.float64, N),
    ("k3", np.float64, N),
    ("k4", np.float64, N),
    ("boundary_layer", np.float64),
    ("horizon_steps", np.float64),
    ("implicit", np.bool_),
    ("newton_steps", np.int64),  # nftsm.NEWTON_STEPS, as data: numba's cache would not see it change
    ("torque_limit", np.float64, N),  # inf when the law does not saturate
])

OBSERVER = np.dtype([(name, np.float64) for name in ("beta1", "beta2", "beta3", "alpha1", "alpha2", "delta")])

SCRATCH = np.dtype([  # rewritten by every step
    ("M", np.float64, (N, N)),  # M_bar(theta)
    ("bias", np.float64, N),  # C_bar theta_dot + G_bar
    ("L", np.float64, (N, N)),  # M_bar's Cholesky factor
    ("accel", np.float64, N),  # a_eq + a_b
    ("b_u", np.float64, N),  # M_bar^-1 tau, the observer's input
])

TAU, S, E1, E2, F_USED, X3_HAT = range(6)  # rows of the output block, ControlOutput's order


def law_table(gains: NftsmGains, torque_limits: np.ndarray | None, implicit: bool) -> np.ndarray:
    law = np.zeros(1, dtype=LAW)
    for name in ("sigma1", "sigma2", "k1", "k2", "k3", "k4", "boundary_layer", "horizon_steps"):
        law[name] = getattr(gains, name)
    law["implicit"] = implicit
    law["newton_steps"] = NEWTON_STEPS
    # Clipping at +-inf leaves every torque as it is: no separate "unsaturated" branch.
    law["torque_limit"] = np.inf if torque_limits is None else torque_limits
    return law


def observer_table(p: EsoParams) -> np.ndarray:
    obs = np.zeros(1, dtype=OBSERVER)
    for name in OBSERVER.names:
        obs[name] = getattr(p, name)
    return obs


class StepBuffers:
    """What a compiled step needs besides its inputs: the nominal model's table and every
    scratch array, allocated once; one per controller (and so per thread)."""

    def __init__(self, robot: MobileManipulator):
        self.table = kernel_model(robot)
        self.model_scratch = scratch_for(self.table)
        nv = robot.model.nv
        self.model_work = np.zeros((nv, nv + 2 * N))  # reduced_terms' M, T and M T
        self.scratch = np.zeros(1, dtype=SCRATCH)


# -- elementwise, after nftsm.py and eso.py -------------------------------------------------

@jit
def sign(x):
    """np.sign: 0 at 0, NaN at NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0 if x == 0.0 else x


@jit
def sig(x, a):
    """nftsm.sig."""
    return sign(x) * abs(x) ** a


@jit
def implicit_decay(e, b, alpha, steps):
    """nftsm.implicit_decay, one joint: x with x + b sig^alpha(x) = e, by the same
    `steps` Newton steps from the same upper bound (the reasoning is there)."""
    E = abs(e)
    p = 1.0 / alpha
    y = E**alpha
    bound = E / b if b > 0.0 else math.inf
    if bound < y or math.isnan(bound):  # np.minimum, which propagates NaN
        y = bound
    for _ in range(steps):
        yp1 = y ** (p - 1.0)
        slope = p * yp1 + b
        y = y - (yp1 * y + b * y - E) / (slope if slope > 0.0 else 1.0)
    return sign(e) * max(y, 0.0) ** p


@jit
def switching(s, boundary_layer):
    """nftsm.switching."""
    if boundary_layer > 0.0:
        return min(max(s / boundary_layer, -1.0), 1.0)
    return sign(s)


@jit
def fal(e, alpha, delta):
    """eso.fal."""
    a = abs(e)
    if a > delta:
        return sign(e) * a**alpha
    return e / delta ** (1.0 - alpha)


# -- the law over the joints ----------------------------------------------------------------

@jit
def sliding_surface(e1, e2, law, s):
    """s = nftsm.sliding_surface(e1, e2, gains)."""
    g = law[0]
    for i in range(N):
        s[i] = e1[i] + g.k1[i] * sig(e1[i], g.sigma1) + g.k2[i] * sig(e2[i], g.sigma2)


@jit
def equivalent_acceleration(e1, e2, f, theta_ddot_d, law, dt, accel):
    """accel = nftsm.equivalent_acceleration(e1, e2, f, theta_ddot_d, gains, dt): dt = 0 is
    the explicit form, dt > 0 the implicit one."""
    g = law[0]
    alpha = 2.0 - g.sigma2
    for i in range(N):
        c = (1.0 + g.k1[i] * g.sigma1 * abs(e1[i]) ** (g.sigma1 - 1.0)) / (g.sigma2 * g.k2[i])
        if dt > 0.0:
            h = g.horizon_steps * dt
            damping = (implicit_decay(e2[i], c * h, alpha, g.newton_steps) - e2[i]) / h
        else:
            damping = -c * sig(e2[i], alpha)
        accel[i] = damping - f[i] + theta_ddot_d[i]


@jit
def add_reaching_acceleration(s, law, accel):
    """accel += nftsm.reaching_acceleration(s, gains)."""
    g = law[0]
    for i in range(N):
        accel[i] += -g.k3[i] * s[i] - g.k4[i] * switching(s[i], g.boundary_layer)


@jit
def saturated_torque(M, accel, law, tau):
    """tau = clip(M accel, -limit, limit): eq. (21), then the actuators' limits."""
    lim = law[0].torque_limit
    for i in range(N):
        t = 0.0
        for k in range(N):
            t += M[i, k] * accel[k]
        if t > lim[i]:  # np.clip; a NaN stays NaN
            t = lim[i]
        elif t < -lim[i]:
            t = -lim[i]
        tau[i] = t


@jit
def eso_update(z, theta, fresh, b_u, h, obs):
    """z = eso.eso_step(z, y, b_u, h, params) in place, y = theta if fresh else z[0]: on a
    held measurement the innovation is zero and the observer runs on its model alone."""
    p = obs[0]
    for i in range(N):
        z1, z2, z3 = z[0, i], z[1, i], z[2, i]
        e = z1 - (theta[i] if fresh else z1)
        z[0, i] = z1 + h * (z2 - p.beta1 * e)
        z[1, i] = z2 + h * (z3 - p.beta2 * fal(e, p.alpha1, p.delta) + b_u[i])
        z[2, i] = z3 + h * (-p.beta3 * fal(e, p.alpha2, p.delta))


# -- the steps ------------------------------------------------------------------------------

@jit
def nominal_disturbance(km, ws, work, scratch, theta, theta_dot, f):
    """f = -M_bar^-1 (C_bar theta_dot + G_bar), the nominal model's f of eq. (11); leaves
    M_bar in scratch.M."""
    sc = scratch[0]
    reduced_terms(km, ws, theta, theta_dot, sc.M, sc.bias, work, True)
    cholesky_solve(sc.M, sc.bias, sc.L, f)
    for i in range(N):
        f[i] = -f[i]


@jit
def _errors_and_surface(theta, theta_dot, theta_d, theta_d_dot, law, out):
    for i in range(N):
        out[E1, i] = theta[i] - theta_d[i]
        out[E2, i] = theta_dot[i] - theta_d_dot[i]
    sliding_surface(out[E1], out[E2], law, out[S])


@jit
def _torque(theta_d_ddot, law, dt, scratch, out):
    """What both laws share once f_used is known: a_eq + a_b, times M_bar, saturated."""
    sc = scratch[0]
    equivalent_acceleration(out[E1], out[E2], out[F_USED], theta_d_ddot, law, dt if law[0].implicit else 0.0,
                            sc.accel)
    add_reaching_acceleration(out[S], law, sc.accel)
    saturated_torque(sc.M, sc.accel, law, out[TAU])


@jit
def nftsm_step(km, ws, work, scratch, law, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, out):
    """NftsmController.step into out (rows TAU..X3_HAT); f is the nominal model's."""
    _errors_and_surface(theta, theta_dot, theta_d, theta_d_dot, law, out)
    nominal_disturbance(km, ws, work, scratch, theta, theta_dot, out[F_USED])
    _torque(theta_d_ddot, law, dt, scratch, out)


@jit
def eso_nftsm_step(km, ws, work, scratch, law, obs, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt,
                   fresh, z, out):
    """EsoNftsmController.step into out; f is x3_hat, and the observer state z (3, N)
    steps in place on the torque actually sent."""
    sc = scratch[0]
    _errors_and_surface(theta, theta_dot, theta_d, theta_d_dot, law, out)
    reduced_terms(km, ws, theta, theta_dot, sc.M, sc.bias, work, False)  # M_bar only
    for i in range(N):
        out[X3_HAT, i] = z[2, i]
        out[F_USED, i] = z[2, i]
    _torque(theta_d_ddot, law, dt, scratch, out)
    cholesky_solve(sc.M, out[TAU], sc.L, sc.b_u)
    eso_update(z, theta, fresh, sc.b_u, dt, obs)
