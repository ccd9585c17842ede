"""End-effector pose P_e = [X, Y, Z, phi] and its Jacobian with respect to theta_dot.

phi is the end effector's heading: the platform's heading plus joint 1 (joints 2 and 3
pitch about horizontal axes, so they never turn it). Because the platform's pose is not
a function of theta (the rolling constraint does not integrate), FK takes the pose
(x, y, phi_v) as well; the Jacobian maps theta_dot through the non-holonomic map.
"""

from __future__ import annotations

import math

import numpy as np

from mobets.core.model.multibody import MobileManipulator
from mobets.core.model.tool_frame import ToolFrame


class Kinematics:
    """The tool frame of `robot` (compiled, held to pinocchio's by the tests); one per
    thread, since its scratch is rewritten by every call."""

    def __init__(self, robot: MobileManipulator):
        self.robot = robot
        self._tool = ToolFrame(robot)

    def ee_pose(self, pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return self._tool.pose(pose, theta)

    def ee_pose_and_jacobian(self, pose: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P_e and J (4x5) with dP_e/dt = J theta_dot."""
        return self._tool.pose_and_jacobian(pose, theta)


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
