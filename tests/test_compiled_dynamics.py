"""The compiled dynamics against pinocchio, and the compiled plant against its definitions.

pinocchio (through ReducedDynamics) is the oracle: the compiled CRBA and RNEA read its
model's table and must give its M_bar and C_bar theta_dot + G_bar everywhere, for the
nominal robot and for a true one with a payload merged into the last link.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mobets.core.plant import Plant, offset_start

from mobets.core.control.law import make_controller
from mobets.core.model.compiled import CompiledDynamics, kernel_model
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.model.urdf import to_urdf

angles = st.lists(st.floats(-10.0, 10.0), min_size=5, max_size=5)
rates = st.lists(st.floats(-30.0, 30.0), min_size=5, max_size=5)


@pytest.fixture(scope="module")
def pairs(robot, true_model):
    return [(ReducedDynamics(r), CompiledDynamics(r)) for r in (robot, true_model)]


@settings(max_examples=200, deadline=None)
@given(theta=angles, theta_dot=rates)
def test_compiled_terms_are_pinocchios(pairs, theta, theta_dot):
    theta, theta_dot = np.array(theta), np.array(theta_dot)
    for oracle, compiled in pairs:
        M0, h0 = oracle.terms(theta, theta_dot)
        M1, h1 = compiled.terms(theta, theta_dot)
        np.testing.assert_allclose(M1, M0, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(h1, h0, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(h0).max()))


@settings(max_examples=100, deadline=None)
@given(theta=angles, theta_dot=rates, tau=st.lists(st.floats(-5.0, 5.0), min_size=5, max_size=5))
def test_compiled_forward_dynamics_is_pinocchios(pairs, theta, theta_dot, tau):
    for oracle, compiled in pairs:
        expected = oracle.forward(np.array(theta), np.array(theta_dot), np.array(tau))
        got = compiled.forward(np.array(theta), np.array(theta_dot), np.array(tau))
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(expected).max()))


def test_the_payload_is_in_the_table(robot, true_model, scenario):
    # The payload is a fixed link: pinocchio merges it into arm link 3's body, and the
    # table must carry that merged body, or the true robot would lose 0.3 kg.
    nominal, true = kernel_model(robot), kernel_model(true_model)
    assert true["mass"].sum() - nominal["mass"].sum() == pytest.approx(
        scenario.payload.mass_kg + sum(m * (s - 1) for m, s in zip(
            (2.0, 0.5, 0.5, 0.2), (scenario.parameter_errors.platform_mass_scale,
                                   *scenario.parameter_errors.link_mass_scale))), rel=1e-12)


def test_a_joint_the_kernel_cannot_take_is_refused(robot):
    free = copy.copy(robot)  # the same robot on a free-flying root: six velocities in one joint
    free.model = pin.buildModelFromXML(to_urdf(robot.description), pin.JointModelFreeFlyer())
    with pytest.raises(ValueError, match="revolute joints and a planar root"):
        kernel_model(free)


def closed_loop_angles(cfg, scenario, robot, reference, max_step: float, duration_s: float) -> np.ndarray:
    """The joint angles of ESO-NFTSM on the path at 500 Hz, fed the true state (no
    quantization: a count flipped by a 1e-9 rad difference would be a different run)."""
    rate = 500.0
    ref = reference
    n = int(round(duration_s * rate)) + 1
    samples = ref.sample(np.arange(n) / rate)
    plant = Plant.from_config(cfg, scenario, max_step=max_step)
    plant.reset(*offset_start(ref.initial_pose, ref.initial_theta, np.array(cfg.initial_offset.theta_rad), robot))
    ctl = make_controller("eso-nftsm", cfg, ReducedDynamics(robot))
    ctl.reset(plant.theta.copy(), plant.theta_dot.copy())
    out = np.empty((n, 5))
    for k in range(n):
        out[k] = plant.theta
        tau = ctl.step(plant.theta.copy(), plant.theta_dot.copy(), samples.theta[k], samples.theta_dot[k],
                       samples.theta_ddot[k], 1.0 / rate).tau
        plant.advance(1.0 / rate, tau)
    return out


def test_the_plants_step_follows_a_fine_step_integration_over_the_whole_path(cfg, scenario, robot, reference):
    # Issue 9: against RK4 at 0.05 ms, over the 10 s path with the scenario's friction,
    # its step and sine disturbances, the joint angles stay within 1e-4 rad.
    duration = cfg.trajectory.duration_s
    coarse = closed_loop_angles(cfg, scenario, robot, reference, cfg.simulation.plant_max_step_s, duration)
    fine = closed_loop_angles(cfg, scenario, robot, reference, 5e-5, duration)
    gap = np.abs(coarse - fine).max()
    assert gap < 1e-4
    assert math.isfinite(gap) and np.ptp(coarse[:, 0]) > 10.0  # the wheels really drove the path


def test_a_dependent_modules_cache_goes_when_the_model_kernels_change(tmp_path, monkeypatch):
    """numba keys a cache on one file; a module that compiles the model's kernels into its
    own must lose its cache when they change, or it runs the old model silently."""
    import mobets.core.model.compiled as compiled

    module = tmp_path / "dependent.py"
    module.write_text("# compiles the model's kernels\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    entry = cache / "dependent.f-1.py311.nbi"
    entry.write_bytes(b"index")
    assert compiled.invalidate_cache_of(str(module))  # no stamp yet: built against who knows what
    assert not entry.exists()
    entry.write_bytes(b"index")
    assert not compiled.invalidate_cache_of(str(module)) and entry.exists()  # the same kernels: kept
    changed = tmp_path / "compiled.py"
    changed.write_text(compiled.Path(compiled.__file__).read_text() + "\n# an edit\n")
    monkeypatch.setattr(compiled, "__file__", str(changed))
    assert compiled.invalidate_cache_of(str(module)) and not entry.exists()
    entry.write_bytes(b"index")
    assert not compiled.invalidate_cache_of(str(module)) and entry.exists()
    # the same file under another import name (a package moved): its pickled cache would not load
    assert compiled.invalidate_cache_of(str(module), "moved.dependent") and not entry.exists()
