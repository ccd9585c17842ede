"""Han's non-linear extended state observer (paper, eqs. 31-33), discretized.

x1 = theta, x2 = theta_dot and the extended state x3 = f, the total disturbance of eq.
(11), so that x2_dot = x3 + D tau_bar. The observer is integrated by forward Euler at the
control period h, the form Han gives for the discrete ESO:
  e   = z1 - y
  z1 += h (z2 - beta1 e)
  z2 += h (z3 - beta2 fal(e, alpha1, delta) + D tau_bar)
  z3 += h (-beta3 fal(e, alpha2, delta))
Forward Euler is stable here while h w0 stays well below 1 (w0 = 5 rad/s against
h = 1-4 ms), and it needs nothing the loop does not already have.
These are the definitions; compiled.py mirrors them for the step the loop runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EsoParams:
    beta1: float
    beta2: float
    beta3: float
    alpha1: float
    alpha2: float
    delta: float

    @classmethod
    def from_bandwidth(cls, w0: float, alpha1: float, alpha2: float, delta: float) -> EsoParams:
        """beta = (3 w0, 3 w0^2, w0^3) (eq. 33)."""
        return cls(3.0 * w0, 3.0 * w0**2, w0**3, alpha1, alpha2, delta)


def fal(e: np.ndarray, alpha: float, delta: float) -> np.ndarray:
    """|e|^alpha sign(e) outside +-delta, linear e / delta^(1 - alpha) inside (eq. 32).

    The two pieces meet at |e| = delta, so fal is continuous, and the linear piece keeps
    the gain finite near zero where |e|^alpha has infinite slope.
    """
    a = np.abs(e)
    return np.where(a > delta, np.sign(e) * a**alpha, e / delta ** (1.0 - alpha))


def eso_step(z: np.ndarray, y: np.ndarray, b_u: np.ndarray, h: float, p: EsoParams) -> np.ndarray:
    """The observer state z = [z1, z2, z3] (shape (3, n)) one period h later.

    y is the measured position, b_u = D(y) tau_bar the input the plant received.
    """
    e = z[0] - y
    out = np.empty_like(z)
    out[0] = z[0] + h * (z[1] - p.beta1 * e)
    out[1] = z[1] + h * (z[2] - p.beta2 * fal(e, p.alpha1, p.delta) + b_u)
    out[2] = z[2] + h * (-p.beta3 * fal(e, p.alpha2, p.delta))
    return out
