"""Han's non-linear ESO (eqs. 29-33): fal, the gains, and convergence on known signals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.core.control.eso import EsoParams, eso_step, fal
from mobets.core.control.law import EsoNftsmController, make_controller

# The paper's observer (docs/paper-notes.md): w0 = 5, delta = 0.01, alpha1 = 0.5, alpha2 = 0.25.
W0, DELTA, ALPHA1, ALPHA2 = 5.0, 0.01, 0.5, 0.25
H = 0.002
PAPER = EsoParams.from_bandwidth(W0, ALPHA1, ALPHA2, DELTA)

alphas = st.floats(0.05, 1.0)
deltas = st.floats(1e-4, 1.0)


# --- fal (eq. 32) --------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(alpha=alphas, delta=deltas)
def test_fal_is_continuous_at_delta(alpha, delta):
    d = np.array([delta, -delta])
    eps = 1e-9
    below, at, above = fal(d * (1 - eps), alpha, delta), fal(d, alpha, delta), fal(d * (1 + eps), alpha, delta)
    np.testing.assert_allclose(at, np.sign(d) * delta**alpha, rtol=1e-12)
    np.testing.assert_allclose(below, at, rtol=1e-8)
    np.testing.assert_allclose(above, at, rtol=1e-8)


@settings(max_examples=200, deadline=None)
@given(alpha=alphas, delta=deltas, u=st.floats(-1.0, 1.0))
def test_fal_is_linear_inside(alpha, delta, u):
    e = np.array([u * delta])
    np.testing.assert_allclose(fal(e, alpha, delta), e / delta ** (1 - alpha), rtol=1e-12, atol=0)


@settings(max_examples=200, deadline=None)
@given(alpha=alphas, delta=deltas, e=st.floats(-1e3, 1e3))
def test_fal_is_odd_and_a_power_outside(alpha, delta, e):
    x = np.array([e])
    np.testing.assert_array_equal(fal(-x, alpha, delta), -fal(x, alpha, delta))
    if abs(e) > delta:
        np.testing.assert_allclose(fal(x, alpha, delta), math.copysign(abs(e) ** alpha, e), rtol=1e-12)


@settings(max_examples=200, deadline=None)
@given(delta=deltas, e=st.floats(-1e3, 1e3))
def test_fal_with_alpha_one_is_linear(delta, e):
    np.testing.assert_allclose(fal(np.array([e]), 1.0, delta), [e], rtol=1e-15, atol=0)


def test_fal_amplifies_small_errors():
    # What makes the non-linear ESO stiffer than the linear one with the same betas:
    # inside delta the slope is delta^(alpha-1) > 1.
    e = np.array([1e-4])
    assert fal(e, ALPHA2, DELTA)[0] == pytest.approx(1e-4 * DELTA ** (ALPHA2 - 1))
    assert fal(e, ALPHA2, DELTA)[0] > 30 * e[0]


# --- gains (eq. 33) --------------------------------------------------------------------------


@pytest.mark.parametrize("w0", [0.5, 5.0, 12.0])
def test_gains_from_bandwidth(w0):
    p = EsoParams.from_bandwidth(w0, ALPHA1, ALPHA2, DELTA)
    assert (p.beta1, p.beta2, p.beta3) == pytest.approx((3 * w0, 3 * w0**2, w0**3))
    assert (p.alpha1, p.alpha2, p.delta) == (ALPHA1, ALPHA2, DELTA)


def test_paper_gains():
    assert (PAPER.beta1, PAPER.beta2, PAPER.beta3) == pytest.approx((15.0, 75.0, 125.0))


def test_configured_observer_is_the_papers(cfg, dynamics):
    ctl = make_controller("eso-nftsm", cfg, dynamics)
    assert ctl.eso == PAPER


# --- convergence on a double integrator with a known disturbance -----------------------------

B = 2.0  # input gain: x2_dot = f(t) + B u


def simulate(f, duration=8.0, substeps=20):
    """Observer against x1_dot = x2, x2_dot = f(t) + B u, the plant integrated finely.

    u is a PD on the true state plus a slow probing sine, known to the observer; the PD keeps
    the states bounded so the errors below do not depend on how far the plant has drifted.
    Rows: (t, z - x for the three states, f(t)), with z compared at the time it predicts:
    one eso_step at t_k, fed y(t_k) and the input held over [t_k, t_k + H], gives z(t_k + H).
    """
    x1, x2 = 0.1, 0.0
    z = np.array([[x1], [0.0], [0.0]])
    n = int(round(duration / H))
    hh = H / substeps
    rows = np.empty((n, 5))
    for k in range(n):
        t = k * H
        bu = -4.0 * x1 - 4.0 * x2 + 0.5 * math.sin(2 * math.pi * 0.2 * t)
        z = eso_step(z, np.array([x1]), np.array([bu]), H, PAPER)
        for j in range(substeps):  # midpoint rule; its error is far below the observer's
            tj = t + j * hh
            x2m = x2 + hh / 2 * (f(tj) + bu)
            x1, x2 = x1 + hh * x2m, x2 + hh * (f(tj + hh / 2) + bu)
        rows[k] = (t + H, z[0, 0] - x1, z[1, 0] - x2, z[2, 0] - f(t + H), f(t + H))
    return rows


def test_eso_tracks_a_step_disturbance():
    rows = simulate(lambda t: 1.0 if t >= 0.5 else 0.0)
    late = rows[rows[:, 0] >= 3.0]
    # Measured: |z1 - x1| ~ 1e-7, |z2 - x2| ~ 1.4e-4, |z3 - f| ~ 2e-4 (a step of 1).
    # Forward Euler leaves z2 an O(H |x2_dot| / 2) bias, hence the coarser bound there.
    # Bounds are about 10x the measurement.
    assert np.max(np.abs(late[:, 1])) < 1e-6
    assert np.max(np.abs(late[:, 2])) < 2e-3
    assert np.max(np.abs(late[:, 3])) < 2e-3
    # and before the step it had nothing to find: the estimate had settled near 0
    before = rows[(rows[:, 0] > 0.3) & (rows[:, 0] < 0.5)]
    assert np.max(np.abs(before[:, 3])) < 0.05


def test_eso_tracks_a_slow_sinusoid():
    A, freq = 1.0, 0.3
    rows = simulate(lambda t: A * math.sin(2 * math.pi * freq * t))
    late = rows[rows[:, 0] >= 3.0]
    # Measured after 3 s: max |z1 - x1| = 4.5e-4, |z2 - x2| = 6.5e-3, |z3 - f| = 0.34 A.
    # The z3 error is the observer's bandwidth, not a defect: |e| stays under delta, so fal
    # is linear with gains (beta1, beta2 delta^-0.5, beta3 delta^-0.75) = (15, 750, 3953),
    # whose disturbance-error transfer s (s^2 + 15 s + 750) / (s^3 + 15 s^2 + 750 s + 3953)
    # has magnitude 0.339 at 2 pi 0.3 rad/s. Bounds: ~1.5-2x the measurement.
    assert np.max(np.abs(late[:, 1])) < 1e-3
    assert np.max(np.abs(late[:, 2])) < 1.2e-2
    assert np.max(np.abs(late[:, 3])) < 0.45 * A
    # An estimate stuck at 0 would score 1.0 here; the observer's RMS error is a third of f's.
    rel = np.sqrt(np.mean(late[:, 3] ** 2)) / np.sqrt(np.mean(late[:, 4] ** 2))
    assert 0.25 < rel < 0.40


def test_eso_steps_every_joint_independently():
    # Joints share nothing in the observer: a column's result must not depend on the others.
    z = np.array([[0.1, -0.2, 0.0], [0.5, 0.0, -1.0], [2.0, -3.0, 0.0]])
    y, bu = np.array([0.1005, -0.25, 0.001]), np.array([1.0, -2.0, 0.5])
    full = eso_step(z, y, bu, H, PAPER)
    for j in range(3):
        alone = eso_step(z[:, j:j + 1], y[j:j + 1], bu[j:j + 1], H, PAPER)
        np.testing.assert_array_equal(full[:, j], alone[:, 0])


def test_eso_step_is_han_forward_euler():
    z = np.array([[0.3], [0.1], [-0.5]])
    y, bu = np.array([0.2]), np.array([0.7])
    e = 0.1  # z1 - y, outside delta: fal is the power law
    want = [
        0.3 + H * (0.1 - 15.0 * e),
        0.1 + H * (-0.5 - 75.0 * e**0.5 + 0.7),
        -0.5 + H * (-125.0 * e**0.25),
    ]
    np.testing.assert_allclose(eso_step(z, y, bu, H, PAPER)[:, 0], want, rtol=1e-12)


# --- the observer inside the controller ------------------------------------------------------


def test_controller_observer_starts_at_nominal_disturbance(cfg, dynamics):
    ctl = make_controller("eso-nftsm", cfg, dynamics)
    assert isinstance(ctl, EsoNftsmController)
    theta = np.array([0.3, -0.1, 0.2, 0.8, -0.9])
    theta_dot = np.array([1.0, 0.5, -0.2, 0.3, 0.1])
    ctl.reset(theta, theta_dot)
    M, bias = dynamics.terms(theta, theta_dot)
    f_nominal = -np.linalg.solve(M, bias)
    # gravity on the pitch joints makes this a non-trivial start, unlike zeros
    assert np.linalg.norm(f_nominal) > 1.0
    np.testing.assert_allclose(ctl.z[0], theta)
    np.testing.assert_allclose(ctl.z[1], theta_dot)
    np.testing.assert_allclose(ctl.z[2], f_nominal, rtol=1e-12, atol=1e-12)
    # the first step compensates exactly that estimate and reports it as x3_hat
    out = ctl.step(theta, theta_dot, theta, theta_dot, np.zeros(5), H)
    np.testing.assert_allclose(out.x3_hat, f_nominal, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.f_used, f_nominal, rtol=1e-12, atol=1e-12)


def test_nftsm_has_no_estimate(cfg, dynamics):
    out = make_controller("nftsm", cfg, dynamics).step(np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5),
                                                        np.zeros(5), H)
    assert np.isnan(out.x3_hat).all()
