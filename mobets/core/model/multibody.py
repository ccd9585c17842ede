"""The pinocchio model of the mobile manipulator and its non-holonomic velocity map.

Pinocchio's planar root joint takes its velocity in the platform's own frame,
v_base = [v_x, v_y, omega]. The rolling constraint is v_y = 0 and the wheels give
v_x = r (dth_R + dth_L) / 2, omega = r (dth_R - dth_L) / (2 l) (paper, eq. 8). In that frame
the map v = T theta_dot is constant: it is the paper's H = S R (eq. 9) with the rotation
S(phi) taken out, which is why T_dot = 0 and the reduction needs no H_dot term.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from mobets.core.model.description import ACTUATED_JOINTS, TOOL_FRAME, RobotDescription
from mobets.core.model.urdf import to_urdf

N = 5


class MobileManipulator:
    """A pinocchio model with the index maps and the constant map T from theta_dot to v."""

    def __init__(self, desc: RobotDescription):
        self.description = desc
        self.model: pin.Model = pin.buildModelFromXML(to_urdf(desc), pin.JointModelPlanar())
        self.wheel_radius = desc.wheel_radius
        self.half_track = desc.half_track
        joints = {j.name: j for j in desc.joints}
        self.q_index: list[int] = []
        self.q_width: list[int] = []
        v_index: list[int] = []
        for name in ACTUATED_JOINTS:
            jid = self.model.getJointId(name)
            jm = self.model.joints[jid]
            self.q_index.append(jm.idx_q)
            self.q_width.append(jm.nq)
            v_index.append(jm.idx_v)
            self.model.armature[jm.idx_v] = joints[name].armature
        self.v_index = np.array(v_index)
        self.tool_frame = self.model.getFrameId(TOOL_FRAME)
        self.lower = np.array([-np.inf, -np.inf] + [joints[n].limits[0] for n in ACTUATED_JOINTS[2:]])
        self.upper = np.array([np.inf, np.inf] + [joints[n].limits[1] for n in ACTUATED_JOINTS[2:]])

        r, l = self.wheel_radius, self.half_track
        T = np.zeros((self.model.nv, N))
        T[0, :2] = (r / 2, r / 2)
        T[2, :2] = (r / (2 * l), -r / (2 * l))
        T[self.v_index, np.arange(N)] = 1.0
        self.T = T
        # R of eq. (8): [v, omega] = R theta_v_dot
        self.R = np.array([[r / 2, r / 2], [r / (2 * l), -r / (2 * l)]])

    def configuration(self, theta: np.ndarray, base: tuple[float, float, float] = (0.0, 0.0, 0.0), out: np.ndarray | None = None) -> np.ndarray:
        """Pinocchio's q for wheel and arm angles theta and a platform pose (x, y, phi)."""
        q = out if out is not None else np.zeros(self.model.nq)
        x, y, phi = base
        q[0], q[1], q[2], q[3] = x, y, math.cos(phi), math.sin(phi)
        # Python floats and plain ints: indexing numpy with numpy scalars costs several
        # times as much, and this runs on the loop's hot path (the pose feedback) and in
        # every simulated tick (the true end effector)
        for k, width, angle in zip(self.q_index, self.q_width, theta.tolist() if isinstance(theta, np.ndarray) else theta):
            if width == 2:  # continuous joint: (cos, sin)
                q[k], q[k + 1] = math.cos(angle), math.sin(angle)
            else:
                q[k] = angle
        return q

    def velocity(self, theta_dot: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return self.T @ theta_dot
        np.dot(self.T, theta_dot, out=out)
        return out

    def platform_rates(self, phi: float, theta_dot: np.ndarray) -> np.ndarray:
        """[x_dot, y_dot, phi_dot] of the platform (eq. 6 with eq. 8)."""
        v, w = self.R @ theta_dot[:2]
        return np.array([v * math.cos(phi), v * math.sin(phi), w])

    def heading(self, phi0: float, theta: np.ndarray, theta0: np.ndarray) -> float:
        """phi is holonomic: it follows from the wheel angles alone."""
        k = self.wheel_radius / (2 * self.half_track)
        return phi0 + k * ((theta[0] - theta0[0]) - (theta[1] - theta0[1]))


def integrate_platform(pose: np.ndarray, d_left_right: tuple[float, float], model: MobileManipulator) -> np.ndarray:
    """Exact pose after the wheels turn by (d_theta_R, d_theta_L) at a constant ratio (an arc)."""
    dr, dl = d_left_right
    ds = model.wheel_radius * (dr + dl) / 2
    dphi = model.wheel_radius * (dr - dl) / (2 * model.half_track)
    # Python floats: the same doubles, without numpy's per-scalar cost (odometry runs every tick)
    x, y, phi = pose.tolist() if isinstance(pose, np.ndarray) else pose
    if abs(dphi) < 1e-9:  # straight: the chord formula's limit
        mid = phi + dphi / 2
        return np.array([x + ds * math.cos(mid), y + ds * math.sin(mid), phi + dphi])
    radius = ds / dphi
    return np.array([
        x + radius * (math.sin(phi + dphi) - math.sin(phi)),
        y - radius * (math.cos(phi + dphi) - math.cos(phi)),
        phi + dphi,
    ])
