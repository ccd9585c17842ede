"""The NFTSM law (paper, Theorem 1: eqs. 16 and 19-21) as pure functions of arrays.

Everything here is per joint (the paper's gains are diagonal) and works at the level of
accelerations; the caller multiplies by the nominal inertia M_bar_k (eq. 21: D^-1 = M_k).
These are the definitions; compiled.py mirrors each one for the step the loop runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NftsmGains:
    sigma1: float
    sigma2: float
    k1: np.ndarray
    k2: np.ndarray
    k3: np.ndarray
    k4: np.ndarray
    boundary_layer: float = 0.0  # 0: the paper's sign(s); > 0: sat(s / boundary_layer)
    # the implicit e2 term's horizon, in steps: 1 reaches its implicit-Euler value within the
    # step, a deadbeat that a torque held one step longer overshoots by all of it
    horizon_steps: float = 1.0


def sig(x: np.ndarray, a: float) -> np.ndarray:
    """sig^a(x) = |x|^a sign(x), elementwise; 0 at x = 0 for any a > 0."""
    return np.sign(x) * np.abs(x) ** a


def sliding_surface(e1: np.ndarray, e2: np.ndarray, g: NftsmGains) -> np.ndarray:
    """s = e1 + k1 sig^sigma1(e1) + k2 sig^sigma2(e2) (eq. 16)."""
    return e1 + g.k1 * sig(e1, g.sigma1) + g.k2 * sig(e2, g.sigma2)


def equivalent_acceleration(e1: np.ndarray, e2: np.ndarray, f: np.ndarray, theta_ddot_d: np.ndarray, g: NftsmGains,
                            dt: float = 0.0) -> np.ndarray:
    """tau_eq of eq. (19).

    The paper writes ([e2]^(sigma2-1))^-1 e2; elementwise that is sign(e2) |e2|^(2 - sigma2),
    which is finite at e2 = 0 because 0 < 2 - sigma2 < 1. Computing the inverse literally
    would divide by zero: this form is what makes the law non-singular.

    With dt = 0 the term is applied as written (explicit). With dt > 0 it is discretized
    implicitly: the e2 term becomes the acceleration that moves e2 to the implicit-Euler
    solution of e2_dot = -c sig^(2 - sigma2)(e2) over a horizon h = horizon_steps dt (see
    implicit_decay). The explicit form's slope is unbounded at e2 = 0, so at 500 Hz with
    the paper's gains it settles into a period-2 cycle of +-0.1-0.2 rad/s and full-scale
    torque chatter; the implicit form reaches the same surface without overshooting it,
    as long as the torque is held no longer than 2 h: near e2 = 0 the term is -e2 / h.
    """
    c = (1.0 + g.k1 * g.sigma1 * np.abs(e1) ** (g.sigma1 - 1.0)) / (g.sigma2 * g.k2)
    if dt > 0.0:
        h = g.horizon_steps * dt
        damping = (implicit_decay(e2, c * h, 2.0 - g.sigma2) - e2) / h
    else:
        damping = -c * sig(e2, 2.0 - g.sigma2)
    return damping - f + theta_ddot_d


NEWTON_STEPS = 6


def implicit_decay(e: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """x with x + b sig^alpha(x) = e: one implicit-Euler step of x_dot = -(b/h) sig^alpha(x).

    The implicit step of a finite-time law never changes the sign of x and never
    overshoots zero (Acary and Brogliato's argument for implicit sliding modes). For
    |x| = y^(1/alpha), y solves g(y) = y^p + b y - |e| = 0 with p = 1/alpha > 1, convex and
    increasing, so Newton's method from an upper bound, min(|e|^alpha, |e|/b), descends
    monotonically onto the root; six steps reach machine precision from that start.
    """
    E = np.abs(e)
    p = 1.0 / alpha
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.minimum(E**alpha, np.where(b > 0, E / b, np.inf))
    for _ in range(NEWTON_STEPS):
        yp1 = y ** (p - 1.0)
        slope = p * yp1 + b
        # slope is 0 only at y = 0 with b = 0, where the residual is 0 too: y = |e| = 0.
        y = y - (yp1 * y + b * y - E) / np.where(slope > 0, slope, 1.0)
    return np.sign(e) * np.maximum(y, 0.0) ** p


def switching(s: np.ndarray, boundary_layer: float) -> np.ndarray:
    """sign(s), or its boundary-layer approximation sat(s / phi) when phi > 0."""
    if boundary_layer > 0.0:
        return np.clip(s / boundary_layer, -1.0, 1.0)
    return np.sign(s)


def reaching_acceleration(s: np.ndarray, g: NftsmGains) -> np.ndarray:
    """tau_b = -k3 s - k4 sign(s) (eq. 20)."""
    return -g.k3 * s - g.k4 * switching(s, g.boundary_layer)
