"""The reduced dynamics M_bar theta_dd + C_bar theta_d + G_bar = tau_bar (paper, eq. 10).

With the constant map v = T theta_dot (see multibody.py), projecting pinocchio's
M v_dot + C v + g = tau + A^T lambda onto the constraint's null space with T^T gives
  M_bar = T^T M T,  C_bar = T^T C T,  G_bar = T^T g,  tau_bar = T^T B tau = tau,
because T^T A^T = 0 removes the constraint forces and T^T picks the actuated joints.
Property 2 carries over: M_bar_dot - 2 C_bar = T^T (M_dot - 2 C) T is skew-symmetric.

None of these depend on the platform's pose (the floor is level and gravity vertical),
nor on the wheel angles (wheels are balanced), so they are functions of theta alone.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from mobets.core.model.multibody import MobileManipulator


class ReducedDynamics:
    """Evaluates the reduced terms into preallocated buffers; one instance per thread."""

    def __init__(self, robot: MobileManipulator):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self._q = np.zeros(self.model.nq)
        self._v = np.zeros(self.model.nv)
        self._T = robot.T
        self._Tt = np.ascontiguousarray(robot.T.T)

    def _load(self, theta: np.ndarray, theta_dot: np.ndarray | None = None) -> None:
        self.robot.configuration(theta, out=self._q)
        if theta_dot is not None:
            np.dot(self._T, theta_dot, out=self._v)

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        self._load(theta)
        M = pin.crba(self.model, self.data, self._q)  # pinocchio >= 3 fills both triangles
        return self._Tt @ M @ self._T

    def gravity(self, theta: np.ndarray) -> np.ndarray:
        self._load(theta)
        return self._Tt @ pin.computeGeneralizedGravity(self.model, self.data, self._q)

    def coriolis_matrix(self, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        self._load(theta, theta_dot)
        C = pin.computeCoriolisMatrix(self.model, self.data, self._q, self._v)
        return self._Tt @ C @ self._T

    def bias(self, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        """C_bar theta_dot + G_bar in one pass (RNEA with zero acceleration)."""
        self._load(theta, theta_dot)
        return self._Tt @ pin.nonLinearEffects(self.model, self.data, self._q, self._v)

    def terms(self, theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M_bar, C_bar theta_dot + G_bar): what a control step or a plant step needs."""
        self._load(theta, theta_dot)
        M = pin.crba(self.model, self.data, self._q)
        h = pin.nonLinearEffects(self.model, self.data, self._q, self._v)
        return self._Tt @ M @ self._T, self._Tt @ h

    def forward(self, theta: np.ndarray, theta_dot: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """theta_dd for the torques tau (which include any friction or disturbance)."""
        M, h = self.terms(theta, theta_dot)
        return np.linalg.solve(M, tau - h)
