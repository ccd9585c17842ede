"""The closed loop of `mobets simulate`: the true-robot plant, the sensors, and short runs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mobets.core.plant import ExternalTorque, Friction, Plant
from mobets.core.sensors import SensorModel

from mobets import metrics
from mobets.core.config import DEFAULT_CONFIG
from mobets.core.scenario import SineDisturbance, StepDisturbance, load_scenario, parse_scenario
from mobets.core.model.dynamics import ReducedDynamics
from mobets.simulate import Simulation

DURATION, RATE = 1.5, 250.0
CONTROLLERS = ("nftsm", "eso-nftsm")
NOMINAL_SCENARIO = DEFAULT_CONFIG.parent / "scenarios" / "nominal.toml"
ARM_POSTURE = np.array([0.0, 0.0, 0.1, 0.8, -0.9])


@pytest.fixture(scope="module")
def runs(cfg, scenario, reference):
    """Both controllers on the default scenario, run once for every test in this module."""
    return {name: Simulation(cfg, scenario, name, DURATION, RATE, reference=reference).run() for name in CONTROLLERS}


@pytest.fixture(scope="module")
def nominal_scenario():
    return load_scenario(NOMINAL_SCENARIO)


def ee_error_mm(ts):
    return 1e3 * np.linalg.norm(ts["P_e"][:, :3] - ts["P_d"][:, :3], axis=1)


# --- convergence -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", CONTROLLERS)
def test_run_completes_every_tick(runs, name):
    r = runs[name]
    assert r.exit == "completed"
    n = int(DURATION * RATE) + 1
    assert r.timeseries.rows == n
    np.testing.assert_allclose(r.timeseries.time, np.arange(n) / RATE)
    for k in ("theta", "tau", "P_e", "f", "e1"):
        assert np.all(np.isfinite(r.timeseries[k]))


@pytest.mark.parametrize("name", CONTROLLERS)
def test_end_effector_error_converges(cfg, runs, name):
    ts = runs[name].timeseries
    threshold = cfg.metrics.convergence_threshold_mm
    m = metrics.run_metrics(ts, threshold)["tracking"]
    tc = m["convergence_time_s"]
    assert tc is not None and tc < 1.0
    assert m["ee_max_mm_after_convergence"] < threshold
    # Independently of the metrics code: below threshold from tc to the end, above it at the start.
    ee = ee_error_mm(ts)
    assert np.all(ee[ts.time >= tc] < threshold)
    assert ee[0] > 10 * threshold


@pytest.mark.parametrize("name", CONTROLLERS)
def test_joint_errors_shrink_from_the_offset(cfg, runs, name):
    ts = runs[name].timeseries
    offset = np.abs(np.array(cfg.initial_offset.theta_rad))
    err = np.abs(ts["theta"] - ts["theta_d"])
    np.testing.assert_allclose(err[0], offset, rtol=0, atol=1e-9)
    # Over the last quarter second every joint is within a tenth of where it started
    # (measured: at most 5 % on joint 3 with NFTSM, under 2 % elsewhere).
    late = err[ts.time >= DURATION - 0.25]
    assert np.all(late.max(axis=0) < 0.1 * offset)


def test_only_the_eso_controller_estimates(cfg, runs):
    m = {n: metrics.run_metrics(runs[n].timeseries, cfg.metrics.convergence_threshold_mm) for n in CONTROLLERS}
    assert m["nftsm"]["eso"]["disturbance_rel_rms_error"] is None
    rel = m["eso-nftsm"]["eso"]["disturbance_rel_rms_error"]
    # Measured 0.31; an estimate no better than zero would score 1.
    assert rel is not None and rel < 0.6


# --- the plant reports eq. (11) --------------------------------------------------------------


def test_nominal_plant_reports_nominal_disturbance(cfg, robot, nominal_scenario, reference):
    sim = Simulation(cfg, nominal_scenario, "nftsm", 1.0, RATE, reference=reference)
    states = []
    advance = sim.plant.advance

    def recording(dt, tau):
        # The timeseries holds the measured velocity only; f needs the true one.
        states.append((sim.plant.theta.copy(), sim.plant.theta_dot.copy()))
        advance(dt, tau)

    sim.plant.advance = recording
    ts = sim.run().timeseries
    dyn = ReducedDynamics(robot)
    for t in (0.2, 0.4, 0.6, 0.8):
        k = int(round(t * RATE))
        theta, theta_dot = states[k]
        np.testing.assert_array_equal(ts["theta"][k], theta)
        M, bias = dyn.terms(theta, theta_dot)
        f = -np.linalg.solve(M, bias)
        # The reported f is averaged over the period's substeps while this one is its value
        # at the period's start; past the transient they differ by < 3e-4 relative (measured).
        assert np.linalg.norm(ts["f"][k] - f) < 3e-3 * np.linalg.norm(f)


def test_plant_disturbance_is_true_acceleration_minus_nominal_response(cfg, robot, true_model, scenario):
    # With one substep per advance the average is a single exact sample of eq. (11):
    # f = theta_dd - M_k^-1 tau, theta_dd from the true robot with friction and disturbance.
    plant = Plant(true_model, robot, scenario, np.array(cfg.joint_torque_limits), 0.01)
    theta, theta_dot = ARM_POSTURE.copy(), np.array([0.5, -0.2, 0.3, -0.1, 0.2])
    plant.reset(theta, theta_dot, np.zeros(3), t=0.1)
    tau = np.array([0.3, -0.2, 0.5, 1.5, -0.4])
    plant.advance(0.004, tau)
    ext = plant.external(0.1)
    fr = plant.friction(theta_dot)
    true_acc = ReducedDynamics(true_model).forward(theta, theta_dot, tau + ext - fr)
    expected = true_acc - np.linalg.solve(ReducedDynamics(robot).mass_matrix(theta), tau)
    np.testing.assert_allclose(plant.total_disturbance, expected, rtol=1e-10, atol=1e-10)
    # and it is not the plain nominal f: the scenario's uncertainty shows up in it
    M, bias = ReducedDynamics(robot).terms(theta, theta_dot)
    assert np.linalg.norm(plant.total_disturbance + np.linalg.solve(M, bias)) > 0.1


# --- the plant can be advanced by any dt -----------------------------------------------------


def make_plant(cfg, robot, true_model, scenario, theta_dot, max_step=None):
    p = Plant(true_model, robot, scenario, np.array(cfg.joint_torque_limits),
              max_step or cfg.simulation.plant_max_step_s)
    p.reset(ARM_POSTURE, theta_dot, np.array([1.5, 0.0, 0.0]), t=0.0)
    return p


TAU = np.array([0.5, -0.3, 0.2, 2.0, -0.5])


# The default scenario's Coulomb friction is a tanh over 0.01 rad/s, stiff where a velocity
# crosses zero, so at the configured 0.5 ms substep RK4 is only good to a few 1e-4 rad/s
# over 20 ms (measured: a single advance and 7 pieces are each ~3e-4 from a 1 us-step
# solution, and 2.8e-4 apart). With 50 us substeps they agree to 1e-8 (measured): the gap
# is the integrator's error, which falls with the substep, not a dependence on dt.
@pytest.mark.parametrize("pieces, max_step, tol", [
    # The same substep grid (0.02 / 40 = max_step): the same arithmetic, bar the clock's rounding.
    (40, None, 1e-12),
    (3, None, 1e-3),
    (7, None, 1e-3),
    (13, None, 1e-3),
    (3, 5e-5, 1e-7),
    (7, 5e-5, 1e-7),
    (13, 5e-5, 1e-7),
])
@pytest.mark.parametrize("start_rate", [np.zeros(5), np.array([1.0, -0.5, 0.3, 0.1, 0.2])])
def test_one_long_advance_equals_many_short_ones(cfg, robot, true_model, scenario, pieces, max_step, tol, start_rate):
    T = 0.02
    one = make_plant(cfg, robot, true_model, scenario, start_rate, max_step)
    one.advance(T, TAU)
    many = make_plant(cfg, robot, true_model, scenario, start_rate, max_step)
    for _ in range(pieces):
        many.advance(T / pieces, TAU)
    assert many.t == pytest.approx(T, abs=1e-14) and one.t == pytest.approx(T, abs=1e-14)
    np.testing.assert_allclose(many.y, one.y, rtol=0, atol=tol)
    # the run must have moved, or the comparison says nothing
    assert np.max(np.abs(one.y - make_plant(cfg, robot, true_model, scenario, start_rate).y)) > 1e-2


@pytest.mark.parametrize("pieces", [3, 7, 13])
def test_smooth_plant_advances_to_rk4_precision(cfg, robot, nominal_scenario, pieces):
    # Without friction the dynamics are smooth and different grids agree to ~1e-13 (measured).
    from mobets.core.model import true_robot

    true = true_robot(cfg, nominal_scenario)
    one = make_plant(cfg, robot, true, nominal_scenario, np.array([1.0, -0.5, 0.3, 0.1, 0.2]))
    many = make_plant(cfg, robot, true, nominal_scenario, np.array([1.0, -0.5, 0.3, 0.1, 0.2]))
    one.advance(0.1, TAU)
    for _ in range(pieces):
        many.advance(0.1 / pieces, TAU)
    np.testing.assert_allclose(many.y, one.y, rtol=0, atol=1e-9)


def test_plant_ignores_non_positive_dt(cfg, robot, true_model, scenario):
    p = make_plant(cfg, robot, true_model, scenario, np.ones(5))
    before = p.y.copy()
    p.advance(0.0, TAU)
    p.advance(-0.01, TAU)
    np.testing.assert_array_equal(p.y, before)
    assert p.t == 0.0


def test_torques_beyond_the_limits_are_clipped(cfg, robot, true_model, scenario):
    limits = np.array(cfg.joint_torque_limits)
    signs = np.array([1.0, -1.0, 1.0, -1.0, 1.0])
    over = make_plant(cfg, robot, true_model, scenario, np.zeros(5))
    over.advance(0.01, 10 * limits * signs)
    np.testing.assert_array_equal(over.applied_torque, limits * signs)
    at = make_plant(cfg, robot, true_model, scenario, np.zeros(5))
    at.advance(0.01, limits * signs)
    np.testing.assert_array_equal(over.y, at.y)
    # within the limits nothing is touched
    inside = make_plant(cfg, robot, true_model, scenario, np.zeros(5))
    inside.advance(0.01, 0.5 * limits * signs)
    np.testing.assert_array_equal(inside.applied_torque, 0.5 * limits * signs)


# --- disturbance and friction ----------------------------------------------------------------


def test_step_disturbance_switches_on_at_start():
    amp = (0.1, -0.2, 0.3, -0.4, 0.5)
    ext = ExternalTorque((StepDisturbance(kind="step", amplitude_nm=amp, start_s=1.0, stop_s=2.0),))
    np.testing.assert_array_equal(ext(0.0), np.zeros(5))
    np.testing.assert_array_equal(ext(0.999), np.zeros(5))
    np.testing.assert_array_equal(ext(1.0), amp)
    np.testing.assert_array_equal(ext(1.5), amp)
    np.testing.assert_array_equal(ext(2.0), np.zeros(5))
    # open-ended by default
    forever = ExternalTorque((StepDisturbance(kind="step", amplitude_nm=amp, start_s=3.0),))
    np.testing.assert_array_equal(forever(1e6), amp)


def test_sine_disturbance_value_at_known_times():
    amp = np.array([0.05, 0.05, 0.2, 0.3, 0.15])
    sine = SineDisturbance(kind="sine", amplitude_nm=tuple(amp), frequency_hz=0.5, start_s=1.0)
    ext = ExternalTorque((sine,))
    np.testing.assert_array_equal(ext(0.5), np.zeros(5))
    # a quarter period (0.5 s at 0.5 Hz) after the start: the crest
    np.testing.assert_allclose(ext(1.5), amp, rtol=1e-12)
    np.testing.assert_allclose(ext(2.0), 0.0, atol=1e-12)
    np.testing.assert_allclose(ext(2.5), -amp, rtol=1e-12)
    shifted = ExternalTorque((sine.model_copy(update={"phase_rad": math.pi / 2}),))
    np.testing.assert_allclose(shifted(1.0), amp, rtol=1e-12)


def test_disturbances_add_up(scenario):
    # The default scenario: a step from 3 s on top of a 0.5 Hz sine from 0 s.
    ext = ExternalTorque(scenario.disturbance)
    step, sine = scenario.disturbance
    t = 3.5
    want = np.array(step.amplitude_nm) + np.array(sine.amplitude_nm) * math.sin(2 * math.pi * sine.frequency_hz * t)
    np.testing.assert_allclose(ext(t), want, rtol=1e-12)


@settings(max_examples=200, deadline=None)
@given(v=hnp.arrays(np.float64, 5, elements=st.floats(-50.0, 50.0)))
def test_friction_opposes_motion(v):
    fr = Friction((0.05, 0.05, 0.1, 0.15, 0.08), (0.01, 0.01, 0.05, 0.05, 0.03), 0.01)
    force = fr(v)
    # The plant subtracts this from the torque, so it must point along the velocity.
    assert np.all(force * v >= 0)
    assert np.all(force[v != 0] != 0)
    np.testing.assert_array_equal(fr(np.zeros(5)), 0.0)


def test_friction_dissipates_power_in_the_plant(cfg, robot, nominal_scenario):
    from mobets.core.model import true_robot

    rubbing = parse_scenario({"name": "friction only",
                              "friction": {"coulomb_nm": [0.05, 0.05, 0.1, 0.15, 0.08],
                                           "viscous_nms_per_rad": [0.01, 0.01, 0.05, 0.05, 0.03]}})
    true = ReducedDynamics(true_robot(cfg, nominal_scenario))
    theta_dot = np.array([1.0, -0.5, 0.3, -0.2, 0.4])
    dt = 1e-4
    ends = []
    for sc in (nominal_scenario, rubbing):
        p = Plant(true.robot, robot, sc, np.array(cfg.joint_torque_limits), cfg.simulation.plant_max_step_s)
        p.reset(ARM_POSTURE, theta_dot, np.zeros(3))
        p.advance(dt, TAU)
        ends.append(p.theta_dot.copy())
    # The velocity change friction causes, weighted by the inertia, does negative work.
    power = theta_dot @ true.mass_matrix(ARM_POSTURE) @ ((ends[1] - ends[0]) / dt)
    assert power < 0
    # and about as much as -v . tau_f, what it must be to first order
    expected = -theta_dot @ Friction((0.05, 0.05, 0.1, 0.15, 0.08), (0.01, 0.01, 0.05, 0.05, 0.03), 0.01)(theta_dot)
    assert power == pytest.approx(expected, rel=0.05)


# --- sensors ---------------------------------------------------------------------------------


def test_sensor_quanta(cfg):
    s = SensorModel.from_config(cfg)
    gear = cfg.actuators.wheel.gear_ratio
    wheel = 2 * math.pi / (400 * gear)
    arm = 2 * math.pi / 4096
    np.testing.assert_allclose(s.position_quantum, [wheel, wheel, arm, arm, arm], rtol=1e-15)
    arm_rate = 0.229 * 2 * math.pi / 60
    wheel_rate = wheel / cfg.actuators.wheel.velocity_window_s
    np.testing.assert_allclose(s.velocity_quantum, [wheel_rate, wheel_rate, arm_rate, arm_rate, arm_rate], rtol=1e-15)
    # docs/paper-notes.md: one MX-64 count is 1.53 mrad
    assert arm == pytest.approx(1.534e-3, rel=1e-3)


@settings(max_examples=200, deadline=None)
@given(theta=hnp.arrays(np.float64, 5, elements=st.floats(-100.0, 100.0)),
       theta_dot=hnp.arrays(np.float64, 5, elements=st.floats(-40.0, 40.0)))
def test_measurement_is_the_nearest_count(cfg, theta, theta_dot):
    s = SensorModel.from_config(cfg)
    pos, vel = s.measure(theta, theta_dot)
    for meas, truth, q in ((pos, theta, s.position_quantum), (vel, theta_dot, s.velocity_quantum)):
        counts = meas / q
        np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
        assert np.all(np.abs(meas - truth) <= q / 2 * (1 + 1e-9))


# --- interruption ----------------------------------------------------------------------------


def test_keyboard_interrupt_keeps_the_rows_done(cfg, scenario, reference, monkeypatch):
    sim = Simulation(cfg, scenario, "eso-nftsm", 0.5, RATE, reference=reference)
    advance = sim.plant.advance
    calls = {"n": 0}
    STOP = 37

    def interrupted(dt, tau):
        if calls["n"] == STOP:
            raise KeyboardInterrupt
        calls["n"] += 1
        advance(dt, tau)

    monkeypatch.setattr(sim.plant, "advance", interrupted)
    try:
        r = sim.run()
    except KeyboardInterrupt:
        # Escaping, it would abort the whole pytest session instead of failing this test.
        pytest.fail("the run let the KeyboardInterrupt escape")
    assert r.exit == "interrupted"
    assert "interrupted" in r.exit_reason
    ts = r.timeseries
    # Ticks 0..STOP-1 finished; the tick whose advance was interrupted is not counted.
    assert ts.rows == STOP
    np.testing.assert_allclose(ts.time, np.arange(STOP) / RATE)
    for k in ("theta", "tau", "f", "x3_hat", "P_e"):
        assert ts[k].shape[0] == STOP
        assert np.all(np.isfinite(ts[k]))
    # what was kept is still a valid run to report on
    m = metrics.run_metrics(ts, cfg.metrics.convergence_threshold_mm)
    assert math.isfinite(m["tracking"]["ee_rms_mm"])
