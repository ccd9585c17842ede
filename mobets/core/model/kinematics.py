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
        self._frame = robot.tool_frame
        self._oMf = self.data.oMf  # the bound vector itself: looking it up again costs a wrapper each time

    def _place(self, pose, theta) -> None:
        """The joints' placements and the tool frame's alone: framesForwardKinematics would
        place every frame of the description (its links and fixed joints), for the same
        tool frame to the bit."""
        self.robot.configuration(theta, (pose[0], pose[1], pose[2]), out=self._q)
        pin.forwardKinematics(self.model, self.data, self._q)
        pin.updateFramePlacement(self.model, self.data, self.robot.tool_frame)

    def ee_pose(self, pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
        self._place(pose, theta)
        return self._pose_of_tool(pose, theta)

    def ee_pose_and_jacobian(self, pose: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P_e and J (4x5) with dP_e/dt = J theta_dot."""
        self.robot.configuration(theta, (pose[0], pose[1], pose[2]), out=self._q)
        J6 = pin.computeFrameJacobian(self.model, self.data, self._q, self._frame, _LWA)
        pin.updateFramePlacement(self.model, self.data, self._frame)
        J = np.empty((4, 5))
        np.matmul(J6[:3], self.robot.T, out=J[:3])
        np.matmul(J6[5], self.robot.T, out=J[3])
        return self._pose_of_tool(pose, theta), J

    def _pose_of_tool(self, pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """[X, Y, Z, phi] of the tool frame as last placed."""
        out = np.empty(4)
        out[:3] = self._oMf[self._frame].translation
        out[3] = pose[2] + theta[2]
        return out


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
