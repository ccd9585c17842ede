"""End-effector pose P_e = [X, Y, Z, phi] and its Jacobian with respect to theta_dot.

phi is the end effector's heading: the platform's heading plus joint 1 (joints 2 and 3
pitch about horizontal axes, so they never turn it). Because the platform's pose is not
a function of theta (the rolling constraint does not integrate), FK takes the pose
(x, y, phi_v) as well; the Jacobian maps theta_dot through the non-holonomic map.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from mobets.core.model.multibody import MobileManipulator

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Kinematics:
    def __init__(self, robot: MobileManipulator):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self._q = np.zeros(self.model.nq)

    def _place(self, pose, theta) -> None:
        self.robot.configuration(theta, (pose[0], pose[1], pose[2]), out=self._q)
        pin.framesForwardKinematics(self.model, self.data, self._q)

    def ee_pose(self, pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
        self._place(pose, theta)
        p = self.data.oMf[self.robot.tool_frame].translation
        return np.array([p[0], p[1], p[2], pose[2] + theta[2]])

    def ee_pose_and_jacobian(self, pose: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P_e and J (4x5) with dP_e/dt = J theta_dot."""
        self.robot.configuration(theta, (pose[0], pose[1], pose[2]), out=self._q)
        J6 = pin.computeFrameJacobian(self.model, self.data, self._q, self.robot.tool_frame, _LWA)
        pin.updateFramePlacement(self.model, self.data, self.robot.tool_frame)
        p = self.data.oMf[self.robot.tool_frame].translation
        J = np.empty((4, 5))
        J[:3] = J6[:3] @ self.robot.T
        J[3] = J6[5] @ self.robot.T
        return np.array([p[0], p[1], p[2], pose[2] + theta[2]]), J


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
