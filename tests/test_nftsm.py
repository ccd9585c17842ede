"""The NFTSM law (eqs. 16, 19-21) and the two controllers built on it.

The law's selling point is that it is non-singular: every term must stay finite at
e1 = 0 and e2 = 0 exactly, which is where a literal reading of eq. (19) divides by zero.
The property tests therefore force exact zeros (+0.0 and -0.0) into the inputs instead
of hoping hypothesis happens upon them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mobets.core.control.law import (
    CONTROLLERS,
    EsoNftsmController,
    NftsmController,
    gains_from_config,
    make_controller,
)
from mobets.core.control.nftsm import (
    equivalent_acceleration,
    implicit_decay,
    reaching_acceleration,
    sig,
    sliding_surface,
)
from mobets.core.model.dynamics import ReducedDynamics

N = 5
BOUND = 1e3

# Exact zeros get their own branch so that a good share of the elements hits them.
zero = st.sampled_from([0.0, -0.0])
bounded = st.floats(-BOUND, BOUND, allow_nan=False, allow_infinity=False)
value = st.one_of(zero, bounded)
vec = hnp.arrays(np.float64, N, elements=value)
ZEROS = np.zeros(N)

PROPERTY = settings(max_examples=200, deadline=None)


@pytest.fixture(scope="module")
def gains(cfg):
    return gains_from_config(cfg)


def with_layer(g, phi):
    return dataclasses.replace(g, boundary_layer=phi)


# --- sig ---------------------------------------------------------------------------------


@pytest.mark.parametrize("a", [0.25, 1.0 / 3.0, 1.0, 5.0 / 3.0, 2.0])
def test_sig_is_zero_at_zero(a):
    assert sig(np.array([0.0, -0.0]), a).tolist() == [0.0, 0.0]


# Magnitudes from 1e-100 up: below that |x|^2 underflows to 0 and "keeps the sign" would
# be a statement about the number format.
sig_input = st.one_of(zero, st.floats(1e-100, BOUND), st.floats(-BOUND, -1e-100))


@PROPERTY
@given(x=hnp.arrays(np.float64, N, elements=sig_input), a=st.sampled_from([0.2, 1.0 / 3.0, 0.5, 1.0, 5.0 / 3.0, 2.0]))
def test_sig_is_odd_and_keeps_the_sign(x, a):
    y = sig(x, a)
    np.testing.assert_array_equal(sig(-x, a), -y)
    assert np.all(np.sign(y) == np.sign(x))
    np.testing.assert_allclose(np.abs(y), np.abs(x) ** a, rtol=1e-15)


# --- finiteness everywhere, zeros included --------------------------------------------------


@PROPERTY
@given(e1=vec, e2=vec)
@example(e1=ZEROS, e2=ZEROS)
def test_sliding_surface_is_finite(gains, e1, e2):
    s = sliding_surface(e1, e2, gains)
    assert np.all(np.isfinite(s))
    # On the surface's origin s vanishes; a non-zero s there would bias the reaching law.
    np.testing.assert_array_equal(s[(e1 == 0) & (e2 == 0)], 0.0)


@PROPERTY
@given(e1=vec, e2=vec, f=vec, acc_d=vec, dt=st.one_of(st.just(0.0), st.floats(1e-6, 0.1)))
@example(e1=ZEROS, e2=ZEROS, f=ZEROS, acc_d=ZEROS, dt=0.0)
@example(e1=ZEROS, e2=ZEROS, f=ZEROS, acc_d=ZEROS, dt=0.002)
def test_equivalent_acceleration_is_finite(gains, e1, e2, f, acc_d, dt):
    a = equivalent_acceleration(e1, e2, f, acc_d, gains, dt)
    assert np.all(np.isfinite(a))
    # With e2 = 0 the damping term must vanish whatever e1 is (explicit and implicit alike).
    at_rest = e2 == 0
    np.testing.assert_array_equal(a[at_rest], (acc_d - f)[at_rest])


@PROPERTY
@given(s=vec, phi=st.one_of(st.just(0.0), st.floats(1e-6, 10.0)))
@example(s=ZEROS, phi=0.0)
def test_reaching_acceleration_is_finite(gains, s, phi):
    r = reaching_acceleration(s, with_layer(gains, phi))
    assert np.all(np.isfinite(r))
    np.testing.assert_array_equal(r[s == 0], 0.0)


# b > 0: the controller always calls this with b = c dt, c >= 1 / (sigma2 k2) > 0, dt > 0.
positive_b = hnp.arrays(np.float64, N, elements=st.floats(1e-6, 1e4))


@PROPERTY
@given(e=vec, b=positive_b, alpha=st.sampled_from([1.0 / 3.0, 0.2, 0.5, 0.9]))
@example(e=ZEROS, b=np.full(N, 0.3), alpha=1.0 / 3.0)
def test_implicit_decay_is_finite(e, b, alpha):
    x = implicit_decay(e, b, alpha)
    assert np.all(np.isfinite(x))
    np.testing.assert_array_equal(x[e == 0], 0.0)


# --- the full controllers, through the public step ----------------------------------------


def variant(cfg, discretization, boundary_layer):
    c = cfg.controller.model_copy(update={"discretization": discretization, "boundary_layer": boundary_layer})
    return cfg.model_copy(update={"controller": c})


angle = st.floats(-math.pi, math.pi)
rate = st.floats(-20.0, 20.0)
# Errors kept to what a running robot can show, with exact zeros as often as not.
small_error = st.one_of(zero, st.floats(-2.0, 2.0))


@pytest.mark.parametrize("name", ["nftsm", "eso-nftsm"])
@pytest.mark.parametrize("discretization", ["implicit", "explicit"])
@settings(max_examples=100, deadline=None)
@given(
    theta_d=hnp.arrays(np.float64, N, elements=angle),
    theta_d_dot=hnp.arrays(np.float64, N, elements=rate),
    theta_d_ddot=hnp.arrays(np.float64, N, elements=st.floats(-50.0, 50.0)),
    e1=hnp.arrays(np.float64, N, elements=small_error),
    e2=hnp.arrays(np.float64, N, elements=small_error),
    dt=st.sampled_from([0.001, 0.002, 0.004, 0.02]),
    phi=st.sampled_from([0.0, 0.005]),
)
@example(theta_d=np.array([0.0, 0.0, 0.0, 0.8, -0.9]), theta_d_dot=ZEROS, theta_d_ddot=ZEROS, e1=ZEROS, e2=ZEROS,
         dt=0.002, phi=0.0)
def test_controllers_step_is_finite_and_saturated(cfg, robot, name, discretization, theta_d, theta_d_dot,
                                                  theta_d_ddot, e1, e2, dt, phi):
    c = variant(cfg, discretization, phi)
    assert c.controller.saturate
    ctl = make_controller(name, c, ReducedDynamics(robot))
    # Adding an exact 0.0 leaves theta equal to theta_d bit for bit: a true zero error.
    theta, theta_dot = theta_d + e1, theta_d_dot + e2
    ctl.reset(theta, theta_dot)
    limits = np.array(cfg.joint_torque_limits)
    for _ in range(3):  # a few steps so the ESO's own state is exercised too
        out = ctl.step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt)
        for field in (out.tau, out.s, out.e1, out.e2):
            assert np.all(np.isfinite(field))
        assert np.all(np.abs(out.tau) <= limits)
        np.testing.assert_array_equal(out.e1[e1 == 0], 0.0)
        np.testing.assert_array_equal(out.e2[e2 == 0], 0.0)


def test_saturation_is_what_bounds_the_torque(cfg, robot):
    # Without this, the bound in the test above could hold only because the torques are small.
    unsat = cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"saturate": False})})
    theta_d = np.array([0.0, 0.0, 0.0, 0.8, -0.9])
    args = (theta_d + 1.0, np.full(N, 5.0), theta_d, ZEROS, ZEROS, 0.002)
    free = make_controller("nftsm", unsat, ReducedDynamics(robot)).step(*args).tau.copy()
    clipped = make_controller("nftsm", cfg, ReducedDynamics(robot)).step(*args).tau
    limits = np.array(cfg.joint_torque_limits)
    assert np.any(np.abs(free) > limits)
    np.testing.assert_allclose(clipped, np.clip(free, -limits, limits), rtol=1e-12)


# --- the equivalent control against the paper's formula --------------------------------------


@PROPERTY
@given(e1=vec, e2=vec, f=vec, acc_d=vec)
def test_explicit_equivalent_acceleration_matches_hand_formula(gains, e1, e2, f, acc_d):
    g = gains
    got = equivalent_acceleration(e1, e2, f, acc_d, g, dt=0.0)
    want = np.empty(N)
    for i in range(N):
        # eq. (19) with ([e2]^(sigma2-1))^-1 e2 written as sign(e2) |e2|^(2 - sigma2) (docs/paper-notes.md)
        gain = (1.0 + g.k1[i] * g.sigma1 * abs(e1[i]) ** (g.sigma1 - 1.0)) / (g.sigma2 * g.k2[i])
        want[i] = -math.copysign(1.0, e2[i]) * abs(e2[i]) ** (2.0 - g.sigma2) * gain - f[i] + acc_d[i]
    # The terms are summed in a different order, so allow rounding on the largest of them.
    scale = 1.0 + np.abs(want - acc_d + f) + np.abs(f) + np.abs(acc_d)
    assert np.all(np.abs(got - want) <= 1e-12 * scale)


def test_paper_gains_are_the_ones_used(gains):
    # The hand formula above is only meaningful with the paper's gains in place.
    assert gains.sigma1 == 2.0 and gains.sigma2 == pytest.approx(5.0 / 3.0)
    np.testing.assert_array_equal(gains.k1, [0.001] * N)
    np.testing.assert_array_equal(gains.k2, [0.0018] * N)


# --- the implicit step -----------------------------------------------------------------------

# |e| is either exactly 0 or at least 1e-9 and b at most 1e4, so that the root
# |x| = y^(1/alpha) stays far above the underflow limit (at 1e-9 / 1e4 and alpha = 0.2,
# y^5 ~ 1e-65): below it no float x satisfies the equation and the check would be
# testing the number format, not the solver.
magnitude = st.floats(1e-9, BOUND)
signed = st.one_of(zero, magnitude, magnitude.map(lambda v: -v))


@PROPERTY
@given(e=hnp.arrays(np.float64, N, elements=signed), b=positive_b,
       alpha=st.one_of(st.just(1.0 / 3.0), st.floats(0.2, 0.95)))
def test_implicit_decay_solves_its_equation(e, b, alpha):
    x = implicit_decay(e, b, alpha)
    nz = e != 0
    residual = x + b * sig(x, alpha) - e
    assert np.all(np.abs(residual[nz]) <= 1e-12 * np.abs(e[nz]))
    # Implicit Euler of a finite-time law never crosses zero and never grows.
    assert np.all(np.sign(x[nz]) == np.sign(e[nz]))
    assert np.all(np.abs(x) <= np.abs(e))
    np.testing.assert_array_equal(x[~nz], 0.0)


def test_implicit_decay_limits_of_a_tiny_and_a_huge_gain():
    # A tiny b moves e by b sig^alpha(e) to first order (the rest is O(b^2)): 1e-13 for
    # e = 1e-3, a relative 1e-10, so comparing with e itself at that tolerance would be a
    # coin toss on the last bits. A huge b drives x to (e / b)^(1/alpha).
    e = np.array([0.5, -2.0, 1e-3])
    b, alpha = 1e-12, 1.0 / 3.0
    first_order = e - b * np.sign(e) * np.abs(e) ** alpha
    np.testing.assert_allclose(implicit_decay(e, np.full(3, b), alpha), first_order, rtol=1e-12)
    assert np.all(np.abs(implicit_decay(e, np.full(3, b), alpha)) < np.abs(e))
    big = implicit_decay(e, np.full(3, 1e6), 1.0 / 3.0)
    np.testing.assert_allclose(big, np.sign(e) * (np.abs(e) / 1e6) ** 3, rtol=1e-5)


def test_implicit_acceleration_tends_to_explicit_as_dt_vanishes(gains):
    # Away from e2 = 0 (where the explicit slope is unbounded and the limit is not uniform);
    # over one step's horizon, the bounds' scale (a longer horizon is a longer step).
    gains = dataclasses.replace(gains, horizon_steps=1.0)
    e1 = np.array([0.2, -0.05, 0.0, 0.01, -1.0])
    e2 = np.array([0.1, -0.3, 0.05, -2.0, 1.0])
    f = np.array([1.0, -2.0, 0.5, 3.0, 0.0])
    acc_d = np.array([0.1, 0.2, -0.3, 0.0, 1.0])
    explicit = equivalent_acceleration(e1, e2, f, acc_d, gains, dt=0.0)
    diffs = []
    for dt in (1e-5, 1e-6, 1e-7):
        implicit = equivalent_acceleration(e1, e2, f, acc_d, gains, dt=dt)
        diffs.append(np.max(np.abs(implicit - explicit) / np.abs(explicit)))
    assert diffs[-1] < 1e-4
    # First order in dt: each tenfold step down should shrink the gap about tenfold.
    assert diffs[1] < diffs[0] / 5 and diffs[2] < diffs[1] / 5


def test_implicit_damping_never_overshoots_in_one_period(gains):
    # What the implicit form is for: applied for one period dt, its damping term moves e2
    # to the implicit-Euler point, which keeps e2's sign; the explicit term crosses zero.
    e1, e2, dt = ZEROS, np.full(N, 0.01), 0.002
    zero_f = ZEROS
    imp = equivalent_acceleration(e1, e2, zero_f, ZEROS, gains, dt=dt)
    exp = equivalent_acceleration(e1, e2, zero_f, ZEROS, gains, dt=0.0)
    assert np.all(e2 + dt * imp > 0)
    assert np.all(e2 + dt * exp < 0)


@pytest.mark.parametrize("horizon_steps", [1.0, 2.0, 3.0])
def test_a_torque_held_past_its_horizon_overshoots_only_past_twice_it(gains, horizon_steps):
    """Near e2 = 0 the implicit term is -e2 / h with h = horizon_steps dt: held for h it
    brings e2 to the implicit point, for twice h to about -e2. A deadbeat (one step) held
    over two periods, a deadline the host skipped, crosses zero; two steps do not."""
    g = dataclasses.replace(gains, horizon_steps=horizon_steps)
    e2, dt = np.full(N, 1e-3), 0.004
    damping = equivalent_acceleration(ZEROS, e2, ZEROS, ZEROS, g, dt=dt)
    held_two_periods = e2 + 2 * dt * damping
    assert np.all(held_two_periods < 0) if horizon_steps == 1.0 else np.all(held_two_periods > 0)
    held_twice_h = e2 + 2 * horizon_steps * dt * damping
    assert np.all(held_twice_h < 0) and np.all(held_twice_h > -e2)


# --- the reaching law ------------------------------------------------------------------------


def test_reaching_law_pure_sign(gains):
    g = with_layer(gains, 0.0)
    s = np.array([-3.0, -1e-9, 0.0, 1e-9, 0.7])
    np.testing.assert_allclose(reaching_acceleration(s, g), -g.k3 * s - g.k4 * np.sign(s), rtol=1e-15)
    # The paper's sign switches the full k4 even on the tiniest s.
    assert reaching_acceleration(np.full(N, 1e-12), g)[0] == pytest.approx(-g.k4[0], rel=1e-9)


def test_reaching_law_boundary_layer(gains):
    phi = 0.005
    g = with_layer(gains, phi)
    inside = np.array([-0.004, -1e-4, 0.0, 2e-3, 0.0049])
    np.testing.assert_allclose(reaching_acceleration(inside, g), -(g.k3 + g.k4 / phi) * inside, rtol=1e-12)
    # linear inside: doubling s doubles the output
    np.testing.assert_allclose(reaching_acceleration(inside / 2, g) * 2, reaching_acceleration(inside, g), rtol=1e-12)
    outside = np.array([-3.0, -0.006, 0.0051, 0.1, 10.0])
    np.testing.assert_allclose(reaching_acceleration(outside, g), -g.k3 * outside - g.k4 * np.sign(outside), rtol=1e-15)
    # continuous at |s| = phi
    edge = np.full(N, phi)
    np.testing.assert_allclose(reaching_acceleration(edge * (1 - 1e-12), g), reaching_acceleration(edge * (1 + 1e-12), g),
                               rtol=1e-9)


# --- selecting a controller by name ----------------------------------------------------------


def test_controllers_are_registered_by_name():
    assert set(CONTROLLERS) == {"nftsm", "eso-nftsm"}
    assert CONTROLLERS["nftsm"] is NftsmController
    assert CONTROLLERS["eso-nftsm"] is EsoNftsmController


@pytest.mark.parametrize("name, cls", [("nftsm", NftsmController), ("eso-nftsm", EsoNftsmController)])
def test_make_controller_builds_the_named_law(cfg, dynamics, name, cls):
    ctl = make_controller(name, cfg, dynamics)
    assert type(ctl) is cls
    np.testing.assert_array_equal(ctl.torque_limits, cfg.joint_torque_limits)
    assert ctl.implicit == (cfg.controller.discretization == "implicit")
    assert ctl.gains.boundary_layer == cfg.controller.boundary_layer


def test_make_controller_rejects_unknown_names(cfg, dynamics):
    with pytest.raises(ValueError) as err:
        make_controller("pid", cfg, dynamics)
    msg = str(err.value)
    assert "pid" in msg
    for name in CONTROLLERS:
        assert name in msg
