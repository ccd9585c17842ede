"""Activation: start the trajectory from where the robot is, or drive there first.

If every joint is within `tolerance` of theta_d(0), the trajectory starts at once and the
controller absorbs the offset (as in `mobets simulate`). Otherwise:
- wheels: the reference is aligned to them. A wheel angle is only an encoder's count
  since power-on; driving it back would roll the platform to an arbitrary place, so the
  path starts where the platform stands;
- arm: a joint-space quintic moves each joint from its measured angle to theta_d(0), at
  rest at both ends, no faster than `peak_rate`; the trajectory follows. The approach's
  ticks carry negative times, so the trajectory still starts at t = 0.
"""

from __future__ import annotations

import math

import numpy as np

from mobets.core.reference import ReferenceSamples, quintic


def with_approach(ref: ReferenceSamples, theta0: np.ndarray, dt: float, tolerance: float = 0.3,
                  peak_rate: float = 1.0) -> ReferenceSamples:
    delta = ref.theta[0] - theta0
    if np.all(np.abs(delta) <= tolerance):
        return ref
    if np.any(np.abs(delta[:2]) > tolerance):
        shift = np.zeros(5)
        shift[:2] = -delta[:2]
        ref = ReferenceSamples(ref.t, ref.theta + shift, ref.theta_dot, ref.theta_ddot, ref.pose, ref.P)
        delta[:2] = 0.0
        if np.all(np.abs(delta) <= tolerance):
            return ref
    # The quintic's peak rate is 1.875 x its average.
    duration = max(0.5, 1.875 * float(np.abs(delta).max()) / peak_rate)
    n = int(math.ceil(duration / dt))
    s, ds, dds = quintic(np.arange(n) / n)
    T = n * dt
    theta = theta0 + np.outer(s, delta)
    theta_dot = np.outer(ds / T, delta)
    theta_ddot = np.outer(dds / T**2, delta)
    t = (np.arange(n) - n) * dt
    return ReferenceSamples(
        np.concatenate([t, ref.t]),
        np.vstack([theta, ref.theta]),
        np.vstack([theta_dot, ref.theta_dot]),
        np.vstack([theta_ddot, ref.theta_ddot]),
        np.vstack([np.repeat(ref.pose[:1], n, axis=0), ref.pose]),
        np.vstack([np.repeat(ref.P[:1], n, axis=0), ref.P]),
    )
