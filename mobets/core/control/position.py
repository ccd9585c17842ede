"""A position finer than the encoder's count, from the count and the measured velocity.

The law servos e1 = theta - theta_d. With theta the raw count, a true position anywhere
within half a count of it reads the same, and the error that is left is about one count
over sqrt(12) per joint (0.44 mrad on the MX-64, ~0.2 mm at the end effector with three
joints): the steady floor of every gain in docs/results.md. On a moving joint the
velocity says where between two counts it is. A complementary filter blends the two:

  predicted = p_hat + dt (v_prev + v) / 2          (the velocity, integrated: smooth)
  p_hat     = (1 - w) predicted + w count          (the count, weighed: no drift)

w = 1 is the raw count (the paper's law). A smaller w trusts the integrated velocity
longer; its error is the velocity's quantum integrated over ~1/w periods, against the
count's half a count. Measured in simulation: docs/controllers.md.
"""

from __future__ import annotations

import numpy as np


def blend_position(p_hat: np.ndarray, v_prev: np.ndarray, count: np.ndarray, velocity: np.ndarray, dt: float,
                   count_weight: float) -> np.ndarray:
    """The estimate one period dt later, from the last one and the new measurement."""
    predicted = p_hat + 0.5 * dt * (v_prev + velocity)
    return (1.0 - count_weight) * predicted + count_weight * count  # w = 1: the count, to the bit


class PositionEstimate:
    """The filter's state between steps, updated in place."""

    def __init__(self, count_weight: float, n: int):
        if not 0.0 < count_weight <= 1.0:
            raise ValueError(f"count_weight {count_weight} must lie in (0, 1]")
        self.count_weight = count_weight
        self.p_hat = np.zeros(n)
        self.v_prev = np.zeros(n)
        self.offset = np.zeros(n)  # count - p_hat, what the reference moves by (law.py)

    @property
    def state(self) -> list[np.ndarray]:
        return [self.p_hat, self.v_prev]

    def reset(self, count: np.ndarray, velocity: np.ndarray) -> None:
        self.p_hat[:], self.v_prev[:] = count, velocity

    def update(self, count: np.ndarray, velocity: np.ndarray, dt: float, fresh: bool = True) -> np.ndarray:
        """The position for this step, in place (the loop calls it every tick). A held
        (stale) measurement is not blended in: the estimate runs on at the last velocity
        until fresh data returns."""
        weight = self.count_weight if fresh else 0.0
        p, v = self.p_hat, self.v_prev
        # blend_position, without its temporaries: p + dt (v_prev + v) / 2, then weighed
        v += velocity
        v *= 0.5 * dt
        p += v
        p *= 1.0 - weight
        np.multiply(count, weight, out=v)
        p += v
        v[:] = velocity
        np.subtract(count, p, out=self.offset)
        return p
