"""The compiled tool frame against pinocchio's own algorithms, on the nominal and the true
robot, anywhere (the platform's pose included); and the weighted pseudo-inverse that the
pose feedback and the reference apply with it, against numpy's."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.core.model.compiled import weighted_pinv_times
from mobets.core.model.tool_frame import ToolFrame

angles = st.floats(-math.pi, math.pi)
wheel_angles = st.floats(-50.0, 50.0)
positions = st.floats(-20.0, 20.0)


def pinocchio_pose_and_jacobian(robot, pose, theta):
    """The reference: pinocchio's frame placement and LOCAL_WORLD_ALIGNED Jacobian, reduced by T."""
    model, data = robot.model, robot.model.createData()
    q = robot.configuration(np.asarray(theta), (pose[0], pose[1], pose[2]))
    pin.framesForwardKinematics(model, data, q)
    J6 = pin.computeFrameJacobian(model, data, q, robot.tool_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    p = data.oMf[robot.tool_frame].translation
    J = np.vstack([J6[:3] @ robot.T, J6[5] @ robot.T])
    return np.array([p[0], p[1], p[2], pose[2] + theta[2]]), J


@pytest.fixture(params=["nominal", "true"])
def any_robot(request, robot, true_model):
    return robot if request.param == "nominal" else true_model


@settings(max_examples=60, deadline=None)
@given(x=positions, y=positions, phi=angles, wheels=st.tuples(wheel_angles, wheel_angles),
       arm=st.tuples(angles, angles, angles))
def test_pose_and_jacobian_are_pinocchios(robot, x, y, phi, wheels, arm):
    tool = ToolFrame(robot)
    pose, theta = np.array([x, y, phi]), np.array([*wheels, *arm])
    P_ref, J_ref = pinocchio_pose_and_jacobian(robot, pose, theta)
    P, J = tool.pose_and_jacobian(pose, theta)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tool.pose(pose, theta), P)  # the two entries place the tool alike


def test_the_true_robot_has_its_own_geometry_and_is_pinocchios_too(any_robot):
    rng = np.random.default_rng(3)
    tool = ToolFrame(any_robot)
    for _ in range(20):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi)])
        theta = np.concatenate([rng.uniform(-10, 10, 2), rng.uniform(-2, 2, 3)])
        P_ref, J_ref = pinocchio_pose_and_jacobian(any_robot, pose, theta)
        P, J = tool.pose_and_jacobian(pose, theta)
        np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-12)


def test_inputs_of_any_layout_give_the_same_pose(robot):
    """Rows of a column-sliced table (strided views) and lists go through one contiguous input."""
    tool = ToolFrame(robot)
    table = np.random.default_rng(0).uniform(-1, 1, (4, 16))
    pose, theta = table[1, 0:6:2], table[2, 1:11:2]
    assert not pose.flags.c_contiguous
    np.testing.assert_array_equal(tool.pose(pose, theta), tool.pose(pose.copy(), list(theta)))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.1, 10.0))
def test_weighted_pseudo_inverse_is_numpys(seed, scale):
    rng = np.random.default_rng(seed)
    J = rng.uniform(-1, 1, (4, 5)) * scale
    w_inv = rng.uniform(0.2, 5.0, 5)
    rhs = rng.uniform(-1, 1, 4)
    W = np.diag(w_inv)
    expected = W @ J.T @ np.linalg.solve(J @ W @ J.T, rhs)
    out = np.empty(5)
    weighted_pinv_times(J, w_inv, rhs, np.empty((5, 4)), np.empty((4, 4)), np.empty((4, 4)), np.empty(4), out)
    np.testing.assert_allclose(out, expected, rtol=1e-9, atol=1e-12 * scale)
    np.testing.assert_allclose(J @ out, rhs, rtol=0, atol=1e-9)  # it does move P_e at rhs
