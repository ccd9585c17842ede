"""The tool frame's pose and Jacobian compiled, from the dynamics' joint table.

Why: pinocchio itself places the tool in ~2 µs, but the Python around each call (building
q, the bound frame vector, the reduction of the 6 x nv Jacobian with T) costs ten to
twenty times that on the project's VM, and these run in every simulated tick (the true
end effector), in the loop's pose feedback on its hot path, and in the reference's CLIK
field at start-up. The table is compiled.kernel_model's, read off the same pinocchio
model, so the robot is still described once; tests hold the results to pinocchio's
framesForwardKinematics and computeFrameJacobian.

The platform's pose places the planar root (pinocchio's q = [x, y, cos phi, sin phi]):
the dynamics leave it at its neutral pose, since no reduced term depends on it.
"""

from __future__ import annotations

import math

import numpy as np

from mobets.core.model.compiled import (
    invalidate_cache_of,
    jit,
    joint_frames,
    kernel_model,
    scratch_for,
)
from mobets.core.model.multibody import MobileManipulator, N

invalidate_cache_of(__file__, __name__)  # the joint frames are compiled into this module's cache

MAX_JOINTS = 16

TOOL = np.dtype([
    ("joint", np.int64),  # the table index of the joint the tool frame is fixed to
    ("R", np.float64, (3, 3)),  # the tool frame in that joint's frame
    ("p", np.float64, 3),
    ("chain", np.int8, MAX_JOINTS),  # 1: a joint that moves the tool (that joint or an ancestor; numba takes no bool arrays in records)
])

WORLD = np.dtype([("R", np.float64, (3, 3)), ("p", np.float64, 3)])  # each joint's frame in the world

POSE_ROWS = (0, 1, 2, 5)  # P_e = [X, Y, Z, phi]: the tool's position and its rotation about z


class ToolFrame:
    """The compiled tool frame of one robot; one per thread (its scratch is rewritten)."""

    def __init__(self, robot: MobileManipulator):
        self.table = kernel_model(robot)
        self.scratch = scratch_for(self.table)
        self.world = np.zeros(len(self.table), dtype=WORLD)
        self.tool = tool_record(robot)
        self.state = np.zeros(N + 3)  # [theta, x, y, phi]: one contiguous input for the kernels
        self.J6 = np.zeros((6, robot.model.nv))
        # numba's code loads (or compiles) at the first call: here, never in a loop's tick,
        # where it would stall the first pose-feedback update past the devices' watchdogs
        self.pose_and_jacobian(np.zeros(3), np.zeros(N))

    def _load(self, pose, theta) -> np.ndarray:
        self.state[:N], self.state[N:] = theta, pose
        return self.state

    def pose(self, pose, theta) -> np.ndarray:
        """P_e = [X, Y, Z, phi] at the platform pose (x, y, phi) and joint angles theta."""
        out = np.empty(4)
        tool_pose(self.table, self.scratch, self.world, self.tool, self._load(pose, theta), out)
        return out

    def pose_and_jacobian(self, pose, theta) -> tuple[np.ndarray, np.ndarray]:
        """P_e and J (4 x 5) with dP_e/dt = J theta_dot."""
        P, J = np.empty(4), np.empty((4, N))
        tool_pose_and_jacobian(self.table, self.scratch, self.world, self.tool, self._load(pose, theta),
                               self.J6, P, J)
        return P, J


def tool_record(robot: MobileManipulator) -> np.ndarray:
    model = robot.model
    if model.njoints - 1 > MAX_JOINTS:
        raise ValueError(f"the compiled tool frame takes at most {MAX_JOINTS} joints, the model has {model.njoints - 1}")
    frame = model.frames[robot.tool_frame]
    rec = np.zeros(1, dtype=TOOL)
    rec["joint"] = frame.parentJoint - 1  # pinocchio's joint 0 is the universe
    rec["R"], rec["p"] = frame.placement.rotation, frame.placement.translation
    j = frame.parentJoint
    while j > 0:
        rec["chain"][0, j - 1] = 1
        j = model.parents[j]
    return rec


@jit
def _place_in_world(km, ws, world, state) -> None:
    """Each joint's frame in the world: the root's placed by the platform's pose."""
    joint_frames(km, ws, state[:N])
    x, y, phi = state[N], state[N + 1], state[N + 2]
    c, s = math.cos(phi), math.sin(phi)
    for j in range(len(km)):
        w, o, par = ws[j], world[j], km[j].parent
        if par < 0:  # placement times the planar joint's own motion: Rz(phi), then (x, y, 0)
            for i in range(3):
                o.R[i, 0] = w.R[i, 0] * c + w.R[i, 1] * s
                o.R[i, 1] = w.R[i, 1] * c - w.R[i, 0] * s
                o.R[i, 2] = w.R[i, 2]
                o.p[i] = w.p[i] + w.R[i, 0] * x + w.R[i, 1] * y
            continue
        up = world[par]
        for i in range(3):
            for k in range(3):
                o.R[i, k] = up.R[i, 0] * w.R[0, k] + up.R[i, 1] * w.R[1, k] + up.R[i, 2] * w.R[2, k]
            o.p[i] = up.p[i] + up.R[i, 0] * w.p[0] + up.R[i, 1] * w.p[1] + up.R[i, 2] * w.p[2]


@jit
def _tool_position(world, tool, out) -> None:
    o = world[tool.joint]
    for i in range(3):
        out[i] = o.p[i] + o.R[i, 0] * tool.p[0] + o.R[i, 1] * tool.p[1] + o.R[i, 2] * tool.p[2]


@jit
def tool_pose(km, ws, world, tool, state, out) -> None:
    """out = P_e for state = [theta, x, y, phi]; tool is a one-record array."""
    _place_in_world(km, ws, world, state)
    _tool_position(world, tool[0], out)
    out[3] = state[N + 2] + state[2]  # the platform's heading plus joint 1's


@jit
def tool_pose_and_jacobian(km, ws, world, tool, state, J6, P, J) -> None:
    """P_e and J = dP_e/dtheta_dot: the tool's spatial Jacobian (world-aligned, at its
    origin) over pinocchio's v, reduced by the constant map v = T theta_dot."""
    tool_pose(km, ws, world, tool, state, P)
    chain = tool[0].chain
    J6[:, :] = 0.0
    for j in range(len(km)):
        if chain[j] == 0:
            continue
        rec, o = km[j], world[j]
        rx, ry, rz = P[0] - o.p[0], P[1] - o.p[1], P[2] - o.p[2]
        for d in range(rec.dofs):
            col = rec.idx_v + d
            S = rec.motion[:, d]
            w0 = o.R[0, 0] * S[3] + o.R[0, 1] * S[4] + o.R[0, 2] * S[5]
            w1 = o.R[1, 0] * S[3] + o.R[1, 1] * S[4] + o.R[1, 2] * S[5]
            w2 = o.R[2, 0] * S[3] + o.R[2, 1] * S[4] + o.R[2, 2] * S[5]
            J6[0, col] = o.R[0, 0] * S[0] + o.R[0, 1] * S[1] + o.R[0, 2] * S[2] + w1 * rz - w2 * ry
            J6[1, col] = o.R[1, 0] * S[0] + o.R[1, 1] * S[1] + o.R[1, 2] * S[2] + w2 * rx - w0 * rz
            J6[2, col] = o.R[2, 0] * S[0] + o.R[2, 1] * S[1] + o.R[2, 2] * S[2] + w0 * ry - w1 * rx
            J6[3, col], J6[4, col], J6[5, col] = w0, w1, w2
    for r in range(4):
        row = POSE_ROWS[r]
        for k in range(N):
            s = 0.0
            for j in range(len(km)):
                rec = km[j]
                for d in range(rec.dofs):
                    s += J6[row, rec.idx_v + d] * rec.T[d, k]
            J[r, k] = s
