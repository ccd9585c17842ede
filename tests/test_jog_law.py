"""The jog's profile and law, on their own."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mobets.core.control.jog import JogGains, jog_torque, min_jerk, profile_duration


@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(0.1, 10))
def test_the_profile_goes_from_rest_to_rest_and_stays_within_its_ends(start, end, duration):
    assert min_jerk(0.0, duration, start, end) == pytest.approx((start, 0.0, 0.0), abs=1e-12)
    assert min_jerk(duration, duration, start, end) == (end, 0.0, 0.0)
    lo, hi = min(start, end), max(start, end)
    for t in np.linspace(0, duration, 17):
        q, _, _ = min_jerk(float(t), duration, start, end)
        assert lo - 1e-9 <= q <= hi + 1e-9


@given(st.floats(0.01, 5), st.floats(0.05, 3))
def test_the_peak_speed_is_the_one_asked_for_or_less(distance, speed):
    duration = profile_duration(distance, speed)
    peak = max(abs(min_jerk(float(t), duration, 0.0, distance)[1]) for t in np.linspace(0, duration, 401))
    assert peak <= speed * (1 + 1e-3)


def test_the_law_at_rest_on_target_is_gravity_and_is_clipped():
    mass, gravity = np.eye(2), np.array([0.5, -3.0])
    zero = np.zeros(2)
    tau = jog_torque(mass, gravity, zero, zero, zero, zero, JogGains(), np.array([1.0, 1.0]))
    assert tau.tolist() == [0.5, -1.0]  # gravity, clipped at the limit
    # an error below the target pushes towards it
    assert jog_torque(mass, np.zeros(2), np.array([0.01, 0.0]), zero, zero, zero, JogGains(),
                      np.array([10.0, 10.0]))[0] > 0
