"""The hold the law expects after a host's stalls (mobets/loop/hold.py), and the law's
horizon following it (Controller.hold_steps)."""

from __future__ import annotations

import numpy as np
import pytest

from mobets.core.control.law import make_controller
from mobets.core.model.dynamics import ReducedDynamics
from mobets.loop.hold import HoldEnvelope


def test_a_longer_hold_stretches_the_horizon_by_twice_its_excess_and_ticks_on_time_bring_it_back():
    hold = HoldEnvelope(0.004)
    assert [hold.update(1.0) for _ in range(3)] == [1.0, 1.0, 1.0]  # on time: the one-step law
    assert hold.update(2.0) == 4.0  # a skipped deadline held the torque before two periods
    assert hold.update(1.0) == pytest.approx(4.0 - 0.004 / 0.5)
    assert hold.update(3.0) == 7.0  # a longer skip takes over at once
    assert hold.update(2.0) == pytest.approx(7.0 - 0.004 / 0.5)  # a shorter one does not cut it
    steps = [hold.update(1.0) for _ in range(int(4.0 / 0.004))]  # 4 s on time
    assert all(a >= b for a, b in zip(steps, steps[1:]))
    assert steps[int(2.9 / 0.004)] > 1.0 and steps[-1] == 1.0  # a period less every 0.5 s: 3 s


def test_a_stall_inside_a_tick_stretches_the_horizon_by_its_fraction_and_jitter_or_an_early_write_do_not():
    hold = HoldEnvelope(0.008)
    assert hold.update(1.3) == pytest.approx(1.9)  # held 30 % long: 60 % more horizon
    hold = HoldEnvelope(0.008)
    assert hold.update(0.7) == 1.0  # the tick after a late one: the torque before held short
    assert hold.update(1.08) == 1.0  # a quiet host's jitter: the one-step law
    assert hold.update(1.12) == pytest.approx(1.36)  # past the tolerance, the whole excess counts


def _variant(cfg, horizon_steps: float):
    c = cfg.controller.model_copy(update={"implicit_horizon_steps": horizon_steps})
    return cfg.model_copy(update={"controller": c})


@pytest.mark.parametrize("compiled", [True, False])
def test_a_law_told_its_torque_is_held_two_steps_is_the_two_step_horizon_law(cfg, robot, compiled):
    held = make_controller("eso-nftsm", cfg, ReducedDynamics(robot), compiled=compiled)
    two = make_controller("eso-nftsm", _variant(cfg, 2.0), ReducedDynamics(robot), compiled=compiled)
    rng = np.random.default_rng(5)
    theta, theta_dot = rng.normal(0, 0.3, 5), rng.normal(0, 0.5, 5)
    for ctl in (held, two):
        ctl.reset(theta, theta_dot)
    held.hold_steps = 2.0
    for _ in range(20):
        theta_d, theta_d_dot = theta + rng.normal(0, 1e-3, 5), theta_dot + rng.normal(0, 0.05, 5)
        a = held.step(theta, theta_dot, theta_d, theta_d_dot, np.zeros(5), 0.004).tau.copy()
        b = two.step(theta, theta_dot, theta_d, theta_d_dot, np.zeros(5), 0.004).tau.copy()
        np.testing.assert_array_equal(a, b)
    held.hold_steps = 1.0  # back on time: the one-step law again
    one = make_controller("eso-nftsm", cfg, ReducedDynamics(robot), compiled=compiled)
    assert one.gains.horizon_steps == 1.0
    one.z[:] = held.z
    np.testing.assert_array_equal(held.step(theta, theta_dot, theta, theta_dot, np.zeros(5), 0.004).tau,
                                  one.step(theta, theta_dot, theta, theta_dot, np.zeros(5), 0.004).tau)
