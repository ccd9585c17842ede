"""The platform's pose fed back: theta_d corrected online from the odometry pose.

The paper's law tracks theta_d in joint space. For the arm that is the end effector's
pose; for a non-holonomic platform it is not: a wheel error, once integrated into the
heading, stays there when the wheels come back to theta_d (or when the reference is
aligned to wheels that moved before the run), and the end effector drifts off its path
for good. So the host closes the loop the reference was built with (reference.py) once
more, online, around the pose it measures by odometry:

  delta_dot = J# K (P_d - FK(pose_ahead, theta_d)),   theta_d = theta_ref + delta

with the same weighted pseudo-inverse (the platform covers the distance, the arm keeps
its posture). pose_ahead is where the platform will be once the wheels reach their
reference: the odometry pose rolled on by theta_d - theta of the wheels. So a wheel error
the joint law is about to remove is not corrected twice, only the pose error no wheel
error explains is, and delta's own effect shows at once: the correction is a first-order
kinematic loop, as the reference's own, not an integrator waiting for the platform. With
no pose error FK(pose_d, theta_ref) = P_d, and delta stays zero: the paper's reference is
untouched. Its acceleration is left to the observer: small and smooth, where a
difference of odometry would be noisy. Odometry only: the emulator's ground truth is for
evaluation.
"""

from __future__ import annotations

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.model.kinematics import Kinematics, wrap_angle
from mobets.core.model.multibody import MobileManipulator, integrate_platform
from mobets.core.model.compiled import weighted_pinv_times
from mobets.core.reference import ARM_WEIGHT

POSE_GAIN = 10.0  # 1/s: half the reference's own CLIK gain; a pose error halves in ~70 ms
UPDATE_S = 0.01  # delta's rate is worked out anew at 100 Hz, ten times the gain


class Odometry:
    """The platform's pose from the wheel encoders. It starts where the wheels say the
    platform is: theta_d(0)'s wheel angles are the path's start pose, as in the emulator
    and `simulate` (a wheel offset from them rolled the platform by its arc)."""

    def __init__(self, pose_d0: np.ndarray, theta_d0: np.ndarray, theta0: np.ndarray, robot: MobileManipulator):
        self.robot = robot
        self.pose = integrate_platform(pose_d0, (theta0[0] - theta_d0[0], theta0[1] - theta_d0[1]), robot)
        self.wheels = np.array(theta0[:2], dtype=float)

    def update(self, theta: np.ndarray) -> np.ndarray:
        """The pose after the wheels turned to theta[:2]."""
        right, left = theta[0], theta[1]
        self.pose = integrate_platform(self.pose, (right - self.wheels[0], left - self.wheels[1]), self.robot)
        self.wheels[0], self.wheels[1] = right, left
        return self.pose


class PoseFeedback:
    def __init__(self, robot: MobileManipulator, gain: float = POSE_GAIN, update_s: float = UPDATE_S):
        self.kin = Kinematics(robot)
        self.gain, self.update_s = gain, update_s
        self._since_update = float("inf")
        self.w_inv = np.array([1.0, 1.0, 1 / ARM_WEIGHT, 1 / ARM_WEIGHT, 1 / ARM_WEIGHT])  # W^-1's diagonal
        self._rate_in = np.zeros(4)  # K (P_d - FK), the pseudo-inverse's right-hand side
        self._scratch = (np.zeros((5, 4)), np.zeros((4, 4)), np.zeros((4, 4)), np.zeros(4))
        # the compiled pseudo-inverse loads now, not in the loop's first update (see ToolFrame)
        weighted_pinv_times(np.eye(4, 5), self.w_inv, np.zeros(4), *self._scratch, np.zeros(5))
        self.delta = np.zeros(5)
        self.delta_dot = np.zeros(5)
        self.theta_d = np.zeros(5)
        self.theta_d_dot = np.zeros(5)

    def reset(self) -> None:
        self.delta[:] = 0.0
        self.delta_dot[:] = 0.0
        self._since_update = float("inf")

    def step(self, pose_hat: np.ndarray, theta: np.ndarray, P_d: np.ndarray, theta_ref: np.ndarray,
             theta_ref_dot: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(theta_d, theta_d_dot) for this tick, from the odometry pose and the measured
        theta; delta advances by dt for the next one."""
        d = np.add(theta_ref, self.delta, out=self.theta_d)
        self._since_update += dt
        if self._since_update >= self.update_s:  # in between, delta moves on at its last rate
            self._since_update = 0.0
            ahead = integrate_platform(pose_hat, (d[0] - theta[0], d[1] - theta[1]), self.kin.robot)
            P, J = self.kin.ee_pose_and_jacobian(ahead, d)
            rhs = np.subtract(P_d, P, out=self._rate_in)
            rhs[3] = wrap_angle(rhs[3])
            rhs *= self.gain
            # compiled: numpy's solve and products were ~100 µs of the loop's hot path here
            weighted_pinv_times(J, self.w_inv, rhs, *self._scratch, self.delta_dot)
        np.add(theta_ref_dot, self.delta_dot, out=self.theta_d_dot)
        self.delta += dt * self.delta_dot
        return self.theta_d, self.theta_d_dot


def pose_feedback(cfg: MobetsConfig, robot: MobileManipulator) -> PoseFeedback | None:
    """The configuration's pose feedback, or None where its gain is 0."""
    gain = cfg.trajectory.pose_feedback_gain
    return PoseFeedback(robot, gain) if gain > 0 else None
