"""The position the law servos, finer than a count (mobets/core/control/position.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mobets.core.config import ConfigError, load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.core.control.law import make_controller
from mobets.core.control.position import PositionEstimate, blend_position
from mobets.core.model import nominal_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.sensors import SensorModel
from mobets.metrics import run_metrics
from mobets.simulate import Simulation

N = 5
finite = st.floats(-10.0, 10.0)
vec = hnp.arrays(np.float64, N, elements=finite)
# the first tuning study's law (no count_weight yet): softer switching, where the count's
# half-count wander is what is left of the steady error
TUNED = ("controller.k3=17.8384", "controller.k4=61.5481", "controller.boundary_layer=0.00297586",
         "eso.w0=22.8271", "eso.delta=0.0189547")


@settings(max_examples=200, deadline=None)
@given(p_hat=vec, v_prev=vec, count=vec, velocity=vec, dt=st.floats(1e-4, 0.05))
def test_a_count_weight_of_one_is_the_raw_count(p_hat, v_prev, count, velocity, dt):
    np.testing.assert_array_equal(blend_position(p_hat, v_prev, count, velocity, dt, 1.0), count)


@settings(max_examples=200, deadline=None)
@given(p_hat=vec, v_prev=vec, count=vec, velocity=vec, dt=st.floats(1e-4, 0.05), weight=st.floats(0.01, 1.0))
def test_the_loops_in_place_update_is_the_definition_to_the_bit(p_hat, v_prev, count, velocity, dt, weight):
    estimate = PositionEstimate(weight, N)
    estimate.p_hat[:], estimate.v_prev[:] = p_hat, v_prev
    got = estimate.update(count, velocity, dt)
    np.testing.assert_array_equal(got, blend_position(p_hat, v_prev, count, velocity, dt, weight))
    np.testing.assert_array_equal(estimate.v_prev, velocity)
    np.testing.assert_array_equal(estimate.offset, count - got)


def quantized_swing(amplitude: float, frequency_hz: float, n: int, dt: float, sensors: SensorModel):
    """The arm's first joint swinging as a path moves it: its true positions, and the count
    and velocity the MX-64 reports of them."""
    t = np.arange(n) * dt
    true, rates = np.zeros((n, N)), np.zeros((n, N))
    true[:, 2] = 0.3 + amplitude * np.sin(2 * np.pi * frequency_hz * t)
    rates[:, 2] = amplitude * 2 * np.pi * frequency_hz * np.cos(2 * np.pi * frequency_hz * t)
    measured = [sensors.measure(p, v) for p, v in zip(true, rates)]
    return true[:, 2], np.array([m[0] for m in measured]), np.array([m[1] for m in measured])


@pytest.mark.parametrize("amplitude, frequency_hz", [(0.3, 0.5), (0.05, 0.3), (0.5, 1.0)])
def test_on_a_moving_joint_the_estimate_is_finer_than_a_count(amplitude, frequency_hz):
    """A constant velocity between two of the velocity's units is read with a bias that the
    estimate integrates; a moving path's velocity sweeps through them and the bias averages
    out (measured: 0.25-0.39 of the count's error at w = 0.1)."""
    cfg = load_config()
    sensors, dt = SensorModel.from_config(cfg), 1.0 / cfg.loop.rate_hz
    true, counts, velocities = quantized_swing(amplitude, frequency_hz, 2500, dt, sensors)
    estimate = PositionEstimate(0.1, N)
    estimate.reset(counts[0], velocities[0])
    p = np.array([estimate.update(c, v, dt).copy() for c, v in zip(counts[1:], velocities[1:])])[:, 2]
    settled = slice(250, None)
    count_error = np.sqrt(np.mean((counts[1:, 2] - true[1:])[settled] ** 2))
    estimate_error = np.sqrt(np.mean((p - true[1:])[settled] ** 2))
    quantum = sensors.position_quantum[2]
    assert count_error == pytest.approx(quantum / np.sqrt(12), rel=0.15)  # the count's own floor
    assert estimate_error < 0.5 * count_error


def test_a_held_measurement_is_not_blended_in_the_estimate_runs_on_at_its_velocity():
    estimate = PositionEstimate(0.2, N)
    estimate.reset(np.zeros(N), np.full(N, 1.0))
    stale = np.full(N, 5.0)  # a count far off: it must not pull the estimate
    p = estimate.update(stale, np.full(N, 1.0), 0.01, fresh=False)
    np.testing.assert_allclose(p, np.full(N, 0.01))


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("controller", ["eso-nftsm", "nftsm"])
def test_the_law_servos_the_estimate_not_the_count(controller, compiled):
    cfg = load_config(overrides=("controller.count_weight=0.25",))
    law = make_controller(controller, cfg, ReducedDynamics(nominal_robot(cfg)), compiled=compiled)
    theta, theta_dot, theta_d = np.full(N, 0.1), np.full(N, 0.5), np.full(N, 0.09)
    law.reset(theta, theta_dot)
    count = theta + 0.003  # the next count, one count or two ahead of where 0.5 rad/s puts it
    out = law.step(count, theta_dot, theta_d, np.zeros(N), np.zeros(N), 0.004)
    predicted = theta + 0.004 * theta_dot
    p_hat = 0.75 * predicted + 0.25 * count
    np.testing.assert_allclose(out.e1, p_hat - theta_d, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("weight", ["0", "1.5", "-0.1"])
def test_a_count_weight_outside_zero_to_one_is_refused(weight):
    with pytest.raises(ConfigError, match="count_weight"):
        load_config(overrides=(f"controller.count_weight={weight}",))


def steady_rms_mm(overrides: tuple[str, ...]) -> float:
    cfg = load_config(overrides=overrides)
    result = Simulation(cfg, load_scenario(scenario_path(cfg)), "eso-nftsm", 6.0, 250.0).run()
    return run_metrics(result.timeseries, cfg.metrics.convergence_threshold_mm)["tracking"]["steady"]["rms_mm"]


def test_in_closed_loop_the_estimate_lowers_the_steady_error_below_the_counts_floor():
    """The point of it: the default robot, the tuned law, raw count against the estimate."""
    raw = steady_rms_mm(TUNED)
    blended = steady_rms_mm((*TUNED, "controller.count_weight=0.1"))
    assert raw > 0.18  # the count's floor, ~0.2 mm at the end effector
    assert blended < 0.85 * raw
