"""The platform's pose fed back (mobets/loop/pose_feedback.py): odometry, and theta_d
corrected online so that a pose error the joint-space law cannot see decays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from loop_helpers import PlantHardware

from mobets.core.control.law import make_controller
from mobets.loop.control_loop import ControlLoop
from mobets.loop.pose_feedback import Odometry, PoseFeedback
from mobets.loop.rows import WIDTH
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.model.kinematics import Kinematics
from mobets.core.model.multibody import integrate_platform
from mobets.telemetry.ring import TelemetryRing

RATE = 500.0


def test_odometry_starts_where_the_wheels_place_the_platform_and_follows_them(robot, reference):
    theta_d0, pose_d0 = reference.initial_theta, reference.initial_pose
    theta = theta_d0 + np.array([0.3, -0.1, 0.0, 0.0, 0.0])
    odo = Odometry(pose_d0, theta_d0, theta, robot)
    np.testing.assert_allclose(odo.pose, integrate_platform(pose_d0, (0.3, -0.1), robot))
    # back to theta_d(0) in small steps: back to the path's start (an arc each way)
    for s in np.linspace(1.0, 0.0, 50)[1:]:
        odo.update(theta_d0 + s * np.array([0.3, -0.1, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(odo.pose, pose_d0, atol=1e-9)


def test_without_a_pose_error_the_reference_is_the_papers(robot, reference):
    """On the path, with the wheels at their reference, delta stays zero: theta_d is the
    precomputed reference to the CLIK's own accuracy, at every tick."""
    fb = PoseFeedback(robot, gain=10.0)
    s = reference.sample(np.arange(0, 10.0, 0.05))
    for k in range(len(s.t)):
        theta_d, theta_d_dot = fb.step(s.pose[k], s.theta[k], s.P[k], s.theta[k], s.theta_dot[k], 0.05)
        np.testing.assert_allclose(theta_d, s.theta[k], atol=1e-6)
        np.testing.assert_allclose(theta_d_dot, s.theta_dot[k], atol=1e-5)


def test_a_wheel_error_the_joint_law_will_remove_is_not_corrected_twice(robot, reference):
    """The platform stands where offset wheels rolled it: driving the wheels to theta_d
    brings it back, so the pose feedback leaves theta_d alone."""
    fb = PoseFeedback(robot, gain=10.0)
    offset = np.array([0.2, -0.2, 0.0, 0.0, 0.0])
    pose = integrate_platform(reference.initial_pose, (0.2, -0.2), robot)
    theta_ref = reference.initial_theta
    _, theta_d_dot = fb.step(pose, theta_ref + offset, reference.sample([0.0]).P[0], theta_ref, np.zeros(5), 0.002)
    assert np.abs(theta_d_dot).max() < 1e-6


def test_a_heading_error_moves_the_wheels_reference_to_undo_it(robot, reference):
    fb = PoseFeedback(robot, gain=10.0)
    pose = reference.initial_pose + np.array([0.0, 0.0, 0.05])  # turned 50 mrad, wheels at theta_d
    theta_ref = reference.initial_theta
    _, theta_d_dot = fb.step(pose, theta_ref, reference.sample([0.0]).P[0], theta_ref, np.zeros(5), 0.002)
    heading_rate = robot.wheel_radius / (2 * robot.half_track) * (theta_d_dot[0] - theta_d_dot[1])
    assert heading_rate < -0.1  # it turns back, at about the gain times the error
    assert np.abs(theta_d_dot[2:]).max() < np.abs(theta_d_dot[:2]).max()  # mostly with the wheels


def _run_with_aligned_wheels(cfg, scenario, robot, reference, feedback: PoseFeedback | None) -> float:
    """Lock-step, 3 s, wheels 0.5 rad off theta_d(0): the approach aligns their reference
    and the platform's 0.19 rad heading error is left to whatever feeds the pose back.
    Returns the end effector's final error, mm, from the true state."""
    offset_cfg = cfg.model_copy(update={"initial_offset": cfg.initial_offset.model_copy(
        update={"theta_rad": (0.5, -0.5, 0.05, -0.05, 0.05)})})
    hw = PlantHardware(offset_cfg, scenario)
    n = int(3.0 * RATE) + 1
    samples = reference.sample(np.arange(n) / RATE)
    ring = TelemetryRing.create(n + 8, WIDTH)
    try:
        loop = ControlLoop(hw, make_controller("eso-nftsm", cfg, ReducedDynamics(robot)), samples, robot, ring, RATE,
                           lockstep=True, pose_feedback=feedback)
        res = loop.run()
        assert res.exit == "completed", res.exit_reason
    finally:
        ring.close()
    p = hw.plant
    return 1e3 * float(np.linalg.norm(Kinematics(robot).ee_pose(p.pose, p.theta)[:3] - samples.P[-1][:3]))


def test_a_pose_error_decays_with_the_feedback_and_persists_without(cfg, scenario, robot, reference):
    without = _run_with_aligned_wheels(cfg, scenario, robot, reference, None)
    with_it = _run_with_aligned_wheels(cfg, scenario, robot, reference, PoseFeedback(robot, gain=10.0))
    assert without > 50.0  # the heading error, carried along the path
    assert with_it < 3.0 and math.isfinite(with_it)  # the run's own tracking error mid-path (~1 mm)
