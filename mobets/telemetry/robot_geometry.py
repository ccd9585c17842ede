"""Where to draw the robot, and what the host knows of each tick: the live view's maths.

Rerun-free and I/O-free, so that the live view's geometry can be tested against the model
without a viewer. Everything is computed from the robot description (the same one the URDF
and the pinocchio model come from), so the 3D view cannot drift from the model: a box or
a cylinder per link that has a visual, at that link's frame times the visual's origin.

The platform's pose is not a function of theta (the rolling constraint does not
integrate), so every function takes the pose (x, y, phi) beside theta, as the kinematics do.
live_timeseries turns the loop's ring rows into the Timeseries the plots are drawn from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mobets.loop import rows as ring
from mobets.core.model.description import (
    ACTUATED_JOINTS,
    ARM_JOINTS,
    TOOL_FRAME,
    WHEEL_JOINTS,
)
from mobets.core.model.kinematics import Kinematics
from mobets.core.model.multibody import MobileManipulator
from mobets.timeseries import Timeseries

ROBOT_VIEW_HZ = 30.0  # the 3D robot is drawn at about this rate of robot time: smooth to the eye, cheap


@dataclass(frozen=True)
class Shape:
    """One link's primitive, in the link's own frame (URDF conventions: a cylinder along z)."""

    link: str
    kind: str  # "box" | "cylinder"
    size: tuple[float, ...]  # box: full x, y, z; cylinder: radius, length
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class RobotFrames:
    """Placements for n ticks; positions in metres, quaternions as (x, y, z, w)."""

    centres: np.ndarray  # (n, shapes, 3): each shape's centre, in the order of robot_shapes()
    quaternions: np.ndarray  # (n, shapes, 4)
    joints: np.ndarray  # (n, 3, 3): the origins of arm joints 1, 2, 3
    wheels: np.ndarray  # (n, 2, 3): the wheel centres, right then left (theta's order)
    ee: np.ndarray  # (n, 3): the tool frame, the point P_e's X, Y, Z describe


def robot_shapes(robot: MobileManipulator) -> tuple[Shape, ...]:
    return tuple(Shape(link.name, link.visual.shape, tuple(link.visual.size), tuple(link.visual.color))
                 for link in robot.description.links if link.visual is not None)


def _visual_offsets(robot: MobileManipulator) -> list[tuple[int, pin.SE3]]:
    """(frame id, visual origin in that frame) per shape, in robot_shapes() order."""
    out = []
    for link in robot.description.links:
        if link.visual is None:
            continue
        v = link.visual
        rot = pin.rpy.rpyToMatrix(*v.origin_rpy)
        out.append((robot.model.getFrameId(link.name), pin.SE3(rot, np.array(v.origin_xyz, dtype=float))))
    return out


def robot_frames(robot: MobileManipulator, pose: np.ndarray, theta: np.ndarray) -> RobotFrames:
    """Forward kinematics of every drawn part for poses (n, 3) and joint angles (n, 5)."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    if pose.shape[0] != theta.shape[0] or pose.shape[1] != 3 or theta.shape[1] != len(ACTUATED_JOINTS):
        raise ValueError(f"pose {pose.shape} and theta {theta.shape}: need (n, 3) and (n, {len(ACTUATED_JOINTS)})")
    model = robot.model
    data = model.createData()  # our own, so the caller's model data is never touched
    offsets = _visual_offsets(robot)
    arm = [model.getJointId(j) for j in ARM_JOINTS]
    wheels = [model.getJointId(j) for j in WHEEL_JOINTS]
    tool = model.getFrameId(TOOL_FRAME)
    n, k = len(pose), len(offsets)
    centres, quats = np.empty((n, k, 3)), np.empty((n, k, 4))
    joints, wheel_c, ee = np.empty((n, 3, 3)), np.empty((n, 2, 3)), np.empty((n, 3))
    q = np.zeros(model.nq)
    for i in range(n):
        robot.configuration(theta[i], (pose[i, 0], pose[i, 1], pose[i, 2]), out=q)
        pin.framesForwardKinematics(model, data, q)
        for j, (fid, offset) in enumerate(offsets):
            placed = data.oMf[fid] * offset
            centres[i, j] = placed.translation
            quats[i, j] = pin.Quaternion(placed.rotation).coeffs()  # (x, y, z, w)
        for j, jid in enumerate(arm):
            joints[i, j] = data.oMi[jid].translation
        for j, jid in enumerate(wheels):
            wheel_c[i, j] = data.oMi[jid].translation
        ee[i] = data.oMf[tool].translation
    return RobotFrames(centres, quats, joints, wheel_c, ee)


def ee_poses(kin: Kinematics, pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """P_e = [X, Y, Z, phi] per tick, (n, 4): the model's own forward kinematics, row by row."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    out = np.empty((len(pose), 4))
    for i in range(len(pose)):
        out[i] = kin.ee_pose(pose[i], theta[i])
    return out


def yaw_quaternions(phi: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of a turn by phi about z, (n, 4)."""
    phi = np.asarray(phi, dtype=float)
    out = np.zeros((len(phi), 4))
    out[:, 2], out[:, 3] = np.sin(phi / 2), np.cos(phi / 2)
    return out


def decimation_stride(rate_hz: float, target_hz: float = ROBOT_VIEW_HZ) -> int:
    return max(1, int(round(rate_hz / target_hz)))


def decimated(ticks: np.ndarray, rate_hz: float, target_hz: float = ROBOT_VIEW_HZ) -> np.ndarray:
    """Which ticks to draw the robot at. Chosen by tick number, not by position in a chunk,
    so that the live stream (chunks of any size) and a whole timeseries pick the same ticks."""
    return np.asarray(ticks) % decimation_stride(rate_hz, target_hz) == 0


def tick_numbers(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """The loop's tick index k of t = k T (negative while the robot drives to the path's start)."""
    return np.rint(np.asarray(t, dtype=float) * rate_hz).astype(np.int64)


def rgba8(rgba: tuple[float, ...]) -> tuple[int, ...]:
    return tuple(int(round(255 * c)) for c in rgba)


def live_timeseries(rows: np.ndarray, kin: Kinematics) -> Timeseries:
    """Ring rows as a Timeseries of what the host knows: theta := theta_meas, pose :=
    pose_odom, P_e := FK of both; "f" is absent (only the emulator knows it)."""
    c = ring.columns(rows)
    names = ("theta_meas", "theta_d", "e1", "e2", "s", "tau", "x3_hat", "pose_d", "P_d")
    cols = {k: c[k] for k in names}
    cols["theta"], cols["pose"] = c["theta_meas"], c["pose_odom"]
    cols["P_e"] = ee_poses(kin, c["pose_odom"], c["theta_meas"])
    cols["loop"] = ring.loop_health(c)
    return Timeseries(c["t"][:, 0].copy(), cols, rows=len(rows))
