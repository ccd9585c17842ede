"""The compiled control step (mobets/core/control/compiled.py) against its numpy definitions.

nftsm.py and eso.py define the law; the compiled functions mirror them elementwise, in the
same order of operations, and must agree with them to rounding: each function alone on
random inputs (exact zeros, tiny and huge magnitudes included), the whole step against the
numpy reference step (compiled=False), and both tick by tick along closed-loop runs. The
guarantees test_nftsm.py proves for the numpy functions (finite everywhere, e2 = 0 exactly
leaves no damping) are checked here for the compiled ones too.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mobets.core.control import compiled as kernel
from mobets.core.control.eso import EsoParams, eso_step, fal
from mobets.core.control.law import gains_from_config, make_controller
from mobets.core.control.nftsm import (
    NEWTON_STEPS,
    equivalent_acceleration,
    implicit_decay,
    reaching_acceleration,
    sig,
    sliding_surface,
    switching,
)
from mobets.core.model.dynamics import ReducedDynamics
from mobets.simulate import Simulation

N = 5
ZEROS = np.zeros(N)
# The same libm pow on both sides gives equal bits in practice; numpy's own sqrt or SIMD
# power may differ by an ulp, which a few Newton steps carry a little further.
ULPS = 4e-16
PROPERTY = settings(max_examples=200, deadline=None)

zero = st.sampled_from([0.0, -0.0])
tiny = st.floats(1e-300, 1e-10)
moderate = st.floats(1e-10, 1e3)
huge = st.floats(1e3, 1e8)
magnitude = st.one_of(tiny, moderate, huge)
value = st.one_of(zero, magnitude, magnitude.map(lambda v: -v))
vec = hnp.arrays(np.float64, N, elements=value)
# What test_nftsm.py's finiteness tests take: |x| <= 1e3, zeros as often as not.
bounded = hnp.arrays(np.float64, N, elements=st.one_of(zero, st.floats(-1e3, 1e3)))
positive_b = hnp.arrays(np.float64, N, elements=st.floats(1e-6, 1e4))


def each(fn, *columns):
    """A compiled scalar function over arrays, elementwise."""
    return np.array([fn(*args) for args in zip(*columns)])


def close(got, want, rtol, scale=None):
    """|got - want| <= rtol * scale elementwise (scale: |want| unless given), infs equal."""
    got, want = np.asarray(got), np.asarray(want)
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    inf = ~np.isfinite(want)
    np.testing.assert_array_equal(got[inf], want[inf])
    s = np.abs(want) if scale is None else np.broadcast_to(scale, want.shape)
    fin = ~inf
    assert np.all(np.abs(got[fin] - want[fin]) <= rtol * s[fin]), (got, want)


@pytest.fixture(scope="module")
def gains(cfg):
    return gains_from_config(cfg)


def law(gains, phi=None, limits=None, implicit=True):
    g = gains if phi is None else dataclasses.replace(gains, boundary_layer=phi)
    return kernel.law_table(g, limits, implicit)


# --- elementwise -----------------------------------------------------------------------------


@PROPERTY
@given(x=vec, a=st.sampled_from([0.2, 1.0 / 3.0, 2.0 - 5.0 / 3.0, 0.5, 1.0, 5.0 / 3.0, 2.0]))
def test_sig_is_the_definition(x, a):
    got = each(lambda v: kernel.sig(v, a), x)
    close(got, sig(x, a), ULPS)
    np.testing.assert_array_equal(got[x == 0], 0.0)


@PROPERTY
@given(e=vec, b=positive_b, alpha=st.one_of(st.just(2.0 - 5.0 / 3.0), st.floats(0.2, 0.95)))
@example(e=ZEROS, b=np.full(N, 0.3), alpha=1.0 / 3.0)
def test_implicit_decay_is_the_definition(e, b, alpha):
    got = each(lambda v, w: kernel.implicit_decay(v, w, alpha, NEWTON_STEPS), e, b)
    assert np.all(np.isfinite(got))
    close(got, implicit_decay(e, b, alpha), 10 * ULPS)
    np.testing.assert_array_equal(got[e == 0], 0.0)
    assert np.all(np.abs(got) <= np.abs(e))  # never grows, never crosses zero
    assert np.all(got * e >= 0)


@PROPERTY
@given(s=vec, phi=st.one_of(st.just(0.0), st.floats(1e-6, 10.0)))
def test_switching_is_the_definition(s, phi):
    np.testing.assert_array_equal(each(lambda v: kernel.switching(v, phi), s), switching(s, phi))


@PROPERTY
@given(e=vec, alpha=st.floats(0.05, 1.0), delta=st.floats(1e-4, 1.0))
def test_fal_is_the_definition(e, alpha, delta):
    got = each(lambda v: kernel.fal(v, alpha, delta), e)
    close(got, fal(e, alpha, delta), ULPS)
    np.testing.assert_array_equal(got[e == 0], 0.0)


# --- the law over the joints ------------------------------------------------------------------


@PROPERTY
@given(e1=vec, e2=vec)
@example(e1=ZEROS, e2=ZEROS)
def test_sliding_surface_is_the_definition(gains, e1, e2):
    s = np.empty(N)
    kernel.sliding_surface(e1, e2, law(gains), s)
    want = sliding_surface(e1, e2, gains)
    # rounding on the largest term, which may cancel against the others
    close(s, want, ULPS, 1.0 + np.abs(e1) + gains.k1 * e1**2 + gains.k2 * np.abs(e2) ** gains.sigma2)
    np.testing.assert_array_equal(s[(e1 == 0) & (e2 == 0)], 0.0)


@PROPERTY
@given(e1=vec, e2=vec, f=vec, acc_d=vec, dt=st.one_of(st.just(0.0), st.floats(1e-6, 0.1)))
@example(e1=ZEROS, e2=ZEROS, f=ZEROS, acc_d=ZEROS, dt=0.0)
@example(e1=ZEROS, e2=ZEROS, f=ZEROS, acc_d=ZEROS, dt=0.002)
def test_equivalent_acceleration_is_the_definition(gains, e1, e2, f, acc_d, dt):
    got = np.empty(N)
    kernel.equivalent_acceleration(e1, e2, f, acc_d, law(gains), dt, got)
    want = equivalent_acceleration(e1, e2, f, acc_d, gains, dt)
    damping = want - acc_d + f
    close(got, want, 10 * ULPS, 1.0 + np.abs(damping) + np.abs(f) + np.abs(acc_d))


@PROPERTY
@given(e1=bounded, e2=bounded, f=bounded, acc_d=bounded, dt=st.one_of(st.just(0.0), st.floats(1e-6, 0.1)))
@example(e1=ZEROS, e2=ZEROS, f=ZEROS, acc_d=ZEROS, dt=0.0)
@example(e1=ZEROS, e2=ZEROS, f=ZEROS, acc_d=ZEROS, dt=0.002)
def test_equivalent_acceleration_is_finite_and_still_at_rest(gains, e1, e2, f, acc_d, dt):
    got = np.empty(N)
    kernel.equivalent_acceleration(e1, e2, f, acc_d, law(gains), dt, got)
    assert np.all(np.isfinite(got))
    # e2 = 0 exactly: no damping whatever e1 is, explicit and implicit alike
    at_rest = e2 == 0
    np.testing.assert_array_equal(got[at_rest], (acc_d - f)[at_rest])


@PROPERTY
@given(s=vec, phi=st.one_of(st.just(0.0), st.floats(1e-6, 10.0)))
@example(s=ZEROS, phi=0.0)
def test_reaching_acceleration_is_the_definition(gains, s, phi):
    got = np.zeros(N)
    kernel.add_reaching_acceleration(s, law(gains, phi), got)
    want = reaching_acceleration(s, dataclasses.replace(gains, boundary_layer=phi))
    close(got, want, ULPS)
    np.testing.assert_array_equal(got[s == 0], 0.0)


@pytest.fixture(scope="module")
def mass_matrix(robot):
    return ReducedDynamics(robot).mass_matrix(np.array([0.0, 0.0, 0.3, 0.8, -0.9]))


@PROPERTY
@given(accel=vec, saturate=st.booleans())
def test_saturated_torque_is_clipped_M_accel(cfg, gains, mass_matrix, accel, saturate):
    M = mass_matrix
    limits = np.array(cfg.joint_torque_limits) if saturate else None
    tau = np.empty(N)
    kernel.saturated_torque(M, accel, law(gains, limits=limits), tau)
    want = M @ accel
    if saturate:
        want = np.clip(want, -limits, limits)
    close(tau, want, 10 * ULPS, 1.0 + np.abs(M) @ np.abs(accel))


paper_observer = EsoParams.from_bandwidth(5.0, 0.5, 0.25, 0.01)


@PROPERTY
@given(z=hnp.arrays(np.float64, (3, N), elements=st.one_of(zero, st.floats(-1e3, 1e3))),
       y_offset=hnp.arrays(np.float64, N, elements=st.one_of(zero, st.floats(-1.0, 1.0))),
       b_u=bounded, h=st.sampled_from([0.001, 0.002, 0.004, 0.02]), fresh=st.booleans())
def test_eso_update_is_eso_step(z, y_offset, b_u, h, fresh):
    y = z[0] + y_offset  # exact zeros in the offset: a zero innovation on that joint
    want = eso_step(z, y if fresh else z[0], b_u, h, paper_observer)
    got = z.copy()
    kernel.eso_update(got, y, fresh, b_u, h, kernel.observer_table(paper_observer))
    assert np.all(np.isfinite(got))
    scale = 1.0 + np.abs(z) + h * (np.abs(z[[1, 2, 2]]) + np.abs(b_u) + 1e3)
    close(got, want, ULPS, scale)


# --- the whole step against the reference step --------------------------------------------------

VARIANTS = [(name, disc, phi, 1.0) for name in ("nftsm", "eso-nftsm") for disc in ("implicit", "explicit")
            for phi in (0.0, 0.005)]
# and a stretched horizon, step by step (a whole run of each is a run of the same code)
STEP_VARIANTS = VARIANTS + [(name, "implicit", 0.005, 2.5) for name in ("nftsm", "eso-nftsm")]


def variant(cfg, disc, phi, horizon_steps):
    c = cfg.controller.model_copy(update={"discretization": disc, "boundary_layer": phi,
                                          "implicit_horizon_steps": horizon_steps})
    return cfg.model_copy(update={"controller": c})


@pytest.fixture(scope="module")
def pairs(cfg, robot):
    """(compiled, reference) for every variant, built once: hypothesis resets them."""
    return {v: tuple(make_controller(v[0], variant(cfg, *v[1:]), ReducedDynamics(robot), compiled=c)
                     for c in (True, False)) for v in STEP_VARIANTS}


FIELDS = ("tau", "s", "e1", "e2", "f_used", "x3_hat")


def assert_same_step(a, b, rtol=1e-12):
    """Outputs of the compiled step a and the reference b: normwise within rtol, NaN where
    the reference has NaN (x3_hat of a law without an observer)."""
    np.testing.assert_array_equal(a.e1, b.e1)  # a subtraction, nothing to round differently
    np.testing.assert_array_equal(a.e2, b.e2)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        if np.isnan(y).all():
            continue
        assert np.max(np.abs(x - y)) <= rtol * max(np.max(np.abs(y)), 1e-300), (name, x, y)


angle = st.floats(-np.pi, np.pi)
rate = st.floats(-20.0, 20.0)
small_error = st.one_of(zero, st.floats(1e-12, 1e-6), st.floats(-1e-6, -1e-12), st.floats(-2.0, 2.0))


@pytest.mark.parametrize("v", STEP_VARIANTS, ids=lambda v: "-".join(map(str, v)))
@settings(max_examples=60, deadline=None)
@given(
    theta_d=hnp.arrays(np.float64, N, elements=angle),
    theta_d_dot=hnp.arrays(np.float64, N, elements=rate),
    theta_d_ddot=hnp.arrays(np.float64, N, elements=st.floats(-50.0, 50.0)),
    e1=hnp.arrays(np.float64, N, elements=small_error),
    e2=hnp.arrays(np.float64, N, elements=small_error),
    dt=st.sampled_from([0.001, 0.002, 0.004, 0.02]),
    fresh=st.lists(st.booleans(), min_size=4, max_size=4),
)
@example(theta_d=np.array([0.0, 0.0, 0.0, 0.8, -0.9]), theta_d_dot=ZEROS, theta_d_ddot=ZEROS, e1=ZEROS, e2=ZEROS,
         dt=0.002, fresh=[True, False, False, True])
def test_compiled_step_is_the_reference_step(pairs, v, theta_d, theta_d_dot, theta_d_ddot, e1, e2, dt, fresh):
    new, ref = pairs[v]
    theta, theta_dot = theta_d + e1, theta_d_dot + e2
    new.reset(theta, theta_dot)
    ref.reset(theta, theta_dot)
    if hasattr(ref, "z"):
        np.testing.assert_allclose(new.z, ref.z, rtol=1e-12, atol=1e-12 * np.abs(ref.z).max())
    for k, f in enumerate(fresh):  # a few steps, so that the observer's own state is compared too
        a = new.step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh=f)
        b = ref.step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh=f)
        assert_same_step(a, b)
        assert np.all(np.isfinite(a.tau)) and np.all(np.isfinite(a.s))
        theta = theta + dt * theta_dot  # move on, so that the steps are not all alike


def test_the_default_is_compiled_and_the_interface_unchanged(cfg, dynamics):
    for name in ("nftsm", "eso-nftsm"):
        ctl = make_controller(name, cfg, dynamics)
        assert ctl.compiled
        out = ctl.step(ZEROS, ZEROS, ZEROS, ZEROS, ZEROS, 0.002)
        assert out is ctl.out  # the same buffers, overwritten in place
        for field in FIELDS:
            assert getattr(out, field).shape == (N,)


# --- tick by tick along closed-loop runs ----------------------------------------------------------

class Shadow:
    """Steps the compiled controller, which drives the simulation, and the reference beside
    it on the very same inputs; every 97th tick starts a hold of three stale reads."""

    def __init__(self, new, ref):
        self.new, self.ref, self.k, self.stale = new, ref, 0, 0
        self.worst = dict.fromkeys(FIELDS + ("z1", "z2", "z3"), 0.0)
        self.scale = dict.fromkeys(self.worst, 0.0)

    def _compare(self, name, x, y):
        if np.isnan(y).all():
            return
        self.worst[name] = max(self.worst[name], np.max(np.abs(x - y)))
        self.scale[name] = max(self.scale[name], np.max(np.abs(y)))

    def _compare_observers(self):
        if hasattr(self.ref, "z"):
            for r in range(3):
                self._compare(f"z{r + 1}", self.new.z[r], self.ref.z[r])

    def reset(self, theta, theta_dot):
        self.new.reset(theta, theta_dot)
        self.ref.reset(theta, theta_dot)
        self.held = theta.copy(), theta_dot.copy()
        self._compare_observers()

    def step(self, theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh=True):
        self.k += 1
        if self.k % 97 < 3:
            (theta, theta_dot), fresh = self.held, False
            self.stale += 1
        else:
            self.held = theta.copy(), theta_dot.copy()
        a = self.new.step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh)
        b = self.ref.step(theta, theta_dot, theta_d, theta_d_dot, theta_d_ddot, dt, fresh)
        np.testing.assert_array_equal(a.e1, b.e1)
        for name in FIELDS:
            self._compare(name, getattr(a, name), getattr(b, name))
        self._compare_observers()
        return a


@pytest.mark.parametrize("v", VARIANTS, ids=lambda v: "-".join(map(str, v)))
def test_compiled_step_follows_the_reference_along_a_run(cfg, scenario, reference, v):
    name, disc, phi, horizon_steps = v
    c = variant(cfg, disc, phi, horizon_steps)
    # the whole path (10 s): long enough for the observer's rounding to have accumulated
    sim = Simulation(c, scenario, name, cfg.trajectory.duration_s, cfg.loop.rate_hz, reference=reference)
    shadow = Shadow(sim.controller, make_controller(name, c, ReducedDynamics(sim.nominal), compiled=False))
    sim.controller = shadow
    assert sim.run().exit == "completed"
    assert shadow.stale > 0
    # Each output against its own largest magnitude over the run: where a signal passes
    # through zero, relative to itself would compare rounding with nothing.
    for field, worst in shadow.worst.items():
        assert worst <= 1e-12 * max(shadow.scale[field], 1e-300), (field, worst, shadow.scale[field])
