"""The reduced dynamics compiled: pinocchio's own model, through pinocchio's algorithms
(CRBA and RNEA), in machine code.

Why: the plant needs M_bar and C_bar theta_dot + G_bar ten times per 1 ms frame of robot
time. Through pinocchio's Python bindings each pair costs two binding calls plus the numpy
glue around them (the reduction with T, np.linalg.solve's Python wrapper): ~40 µs per
derivative on the project's VM, ~0.6 ms of CPU per ms of robot time. Here the same
algorithms run over a table read off the pinocchio model (joint placements, inertias,
motion subspaces, armature, gravity), so the robot is still described once, in
description.py, and tests hold the result to pinocchio's crba and nonLinearEffects.

The table is a numpy record array, one record per joint (register tables as data): numba
takes it as one argument, so a call from Python costs ~1 µs, not one unboxing per array.
Joints with an angle in theta are revolute; the planar root has none and sits at its
neutral pose: none of the reduced terms depends on the platform's pose (dynamics.py).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numba
import numpy as np
import pinocchio as pin

from mobets.core.model.description import ACTUATED_JOINTS
from mobets.core.model.multibody import MobileManipulator, N

jit = numba.njit(cache=True, nogil=True)


def invalidate_cache_of(module_file: str, module_name: str = "") -> bool:
    """Make numba recompile the module at module_file if this module changed since.

    numba keys a cached function on the file it is defined in alone, and a module that
    calls these kernels compiles their code into its own: after an edit here (a git pull),
    it would run the old model without a word. So each such module calls this at import,
    before compiling anything: a stamp of this file's source beside its cache says which
    version its cache was built against, and a different one removes the cache. Returns
    whether it did. (Only numba's default cache place, __pycache__ beside the source;
    with NUMBA_CACHE_DIR set, clear that by hand after an edit.) The caller's import name
    is part of the stamp: the cache pickles it, and one built as `firmware_mock.integrator`
    fails to load once the same file is `mobets.core.integrator`."""
    here = Path(__file__)
    stamp = hashlib.sha1(here.read_bytes()).hexdigest() + (f" {module_name}" if module_name else "")
    module = Path(module_file)
    cache = module.parent / "__pycache__"
    marker = cache / f"{module.stem}.depends-on-{here.stem}"
    try:
        if marker.exists() and marker.read_text() == stamp:
            return False
        cache.mkdir(exist_ok=True)
        for old in (*cache.glob(f"{module.stem}.*.nbi"), *cache.glob(f"{module.stem}.*.nbc")):
            old.unlink(missing_ok=True)
        marker.write_text(stamp)
    except OSError:  # a read-only install: numba caches elsewhere, or not at all
        return False
    return True

MAX_DOFS = 3  # a joint's velocity dimension here: the planar root has three

JOINT = np.dtype([
    ("parent", np.int64),  # the parent joint's index in the table, -1 for the universe
    ("angle_of", np.int64),  # index in theta of a revolute joint's angle, -1 for the root
    ("dofs", np.int64),  # velocity dimension
    ("idx_v", np.int64),  # index of its first velocity in pinocchio's v
    ("axis", np.float64, 3),  # a revolute joint's axis, in its own frame
    ("motion", np.float64, (6, MAX_DOFS)),  # S, [linear; angular], zero-padded
    ("T", np.float64, (MAX_DOFS, N)),  # rows of T: this joint's velocities from theta_dot
    ("armature", np.float64, MAX_DOFS),
    ("place_R", np.float64, (3, 3)),  # the joint's placement in its parent's frame
    ("place_p", np.float64, 3),
    ("mass", np.float64),  # the body the joint carries, fixed links merged in
    ("com", np.float64, 3),
    ("inertia", np.float64, (3, 3)),  # about the centre of mass
    ("gravity", np.float64, 3),  # the model's, in every record
])

SCRATCH = np.dtype([  # per joint, rewritten by every call
    ("R", np.float64, (3, 3)),  # the joint's frame in its parent's at the current theta
    ("p", np.float64, 3),
    ("vel", np.float64, 6),  # the body's spatial velocity, in its own frame
    ("acc", np.float64, 6),
    ("force", np.float64, 6),
    ("joint_v", np.float64, 6),  # S qd
    ("c_mass", np.float64),  # composite inertia of the subtree, in the joint's frame
    ("c_com", np.float64, 3),
    ("c_inertia", np.float64, (3, 3)),
    ("rotated", np.float64, (3, 3)),  # scratch: R I
    ("v", np.float64, MAX_DOFS),  # the joint's velocities, accelerations and torques
    ("a", np.float64, MAX_DOFS),
    ("tau", np.float64, MAX_DOFS),
])


def kernel_model(robot: MobileManipulator) -> np.ndarray:
    """The joint table of `robot`'s pinocchio model: what its dynamics need."""
    model = robot.model
    nj = model.njoints - 1  # pinocchio's joint 0 is the universe
    table = np.zeros(nj, dtype=JOINT)
    table["angle_of"] = -1
    for i, name in enumerate(ACTUATED_JOINTS):
        table["angle_of"][model.getJointId(name) - 1] = i
    q0 = pin.neutral(model)
    for j in range(nj):
        jm, rec = model.joints[j + 1], table[j]
        data = jm.createData()
        jm.calc(data, q0)
        S = np.array(data.S).reshape(6, jm.nv)
        revolute = jm.nv == 1 and not S[:3].any()
        if jm.nv > MAX_DOFS or (rec["angle_of"] >= 0) != revolute:
            raise ValueError(f"{jm.shortname()} '{model.names[j + 1]}': the compiled dynamics take revolute "
                             "joints and a planar root")
        rec["parent"], rec["dofs"], rec["idx_v"] = model.parents[j + 1] - 1, jm.nv, jm.idx_v
        rec["motion"][:, :jm.nv] = S
        rec["axis"] = S[3:, 0] if revolute else 0.0
        rec["T"][:jm.nv] = robot.T[jm.idx_v:jm.idx_v + jm.nv]
        rec["armature"][:jm.nv] = model.armature[jm.idx_v:jm.idx_v + jm.nv]
        placement, body = model.jointPlacements[j + 1], model.inertias[j + 1]
        rec["place_R"], rec["place_p"] = placement.rotation, placement.translation
        rec["mass"], rec["com"], rec["inertia"] = body.mass, body.lever, body.inertia
        rec["gravity"] = model.gravity.linear
    return table


def scratch_for(table: np.ndarray) -> np.ndarray:
    return np.zeros(len(table), dtype=SCRATCH)


# -- spatial algebra on 6-vectors [linear; angular] (pinocchio's order) --------------------

@jit
def joint_frames(km, ws, theta) -> None:
    """Each joint's frame in its parent's: its placement times its rotation."""
    for j in range(len(km)):
        rec, w = km[j], ws[j]
        for i in range(3):
            w.p[i] = rec.place_p[i]
        k = rec.angle_of
        if k < 0:
            for i in range(3):
                for c in range(3):
                    w.R[i, c] = rec.place_R[i, c]
            continue
        ax, ay, az = rec.axis[0], rec.axis[1], rec.axis[2]
        c, s = math.cos(theta[k]), math.sin(theta[k])
        t = 1.0 - c
        r00, r01, r02 = c + t * ax * ax, t * ax * ay - s * az, t * ax * az + s * ay
        r10, r11, r12 = t * ax * ay + s * az, c + t * ay * ay, t * ay * az - s * ax
        r20, r21, r22 = t * ax * az - s * ay, t * ay * az + s * ax, c + t * az * az
        P = rec.place_R
        for i in range(3):
            w.R[i, 0] = P[i, 0] * r00 + P[i, 1] * r10 + P[i, 2] * r20
            w.R[i, 1] = P[i, 0] * r01 + P[i, 1] * r11 + P[i, 2] * r21
            w.R[i, 2] = P[i, 0] * r02 + P[i, 1] * r12 + P[i, 2] * r22


@jit
def _act_inv(R, p, m, out) -> None:
    """A motion from the parent's frame into the child's: w' = R^T w, v' = R^T (v - p x w)."""
    wx, wy, wz = m[3], m[4], m[5]
    vx = m[0] - (p[1] * wz - p[2] * wy)
    vy = m[1] - (p[2] * wx - p[0] * wz)
    vz = m[2] - (p[0] * wy - p[1] * wx)
    for i in range(3):
        out[i] = R[0, i] * vx + R[1, i] * vy + R[2, i] * vz
        out[3 + i] = R[0, i] * wx + R[1, i] * wy + R[2, i] * wz


@jit
def _act_force(R, p, f, out, accumulate) -> None:
    """out (+)= a force from the child's frame in the parent's: f' = R f, n' = R n + p x f'."""
    fx = R[0, 0] * f[0] + R[0, 1] * f[1] + R[0, 2] * f[2]
    fy = R[1, 0] * f[0] + R[1, 1] * f[1] + R[1, 2] * f[2]
    fz = R[2, 0] * f[0] + R[2, 1] * f[1] + R[2, 2] * f[2]
    nx = R[0, 0] * f[3] + R[0, 1] * f[4] + R[0, 2] * f[5] + p[1] * fz - p[2] * fy
    ny = R[1, 0] * f[3] + R[1, 1] * f[4] + R[1, 2] * f[5] + p[2] * fx - p[0] * fz
    nz = R[2, 0] * f[3] + R[2, 1] * f[4] + R[2, 2] * f[5] + p[0] * fy - p[1] * fx
    if not accumulate:
        for i in range(6):
            out[i] = 0.0
    out[0] += fx
    out[1] += fy
    out[2] += fz
    out[3] += nx
    out[4] += ny
    out[5] += nz


@jit
def _inertia_times(m, c, I, v, out) -> None:
    """A body's momentum for a motion v: f = m (v - c x w), n = I_c w + c x f."""
    wx, wy, wz = v[3], v[4], v[5]
    fx = m * (v[0] - (c[1] * wz - c[2] * wy))
    fy = m * (v[1] - (c[2] * wx - c[0] * wz))
    fz = m * (v[2] - (c[0] * wy - c[1] * wx))
    out[0], out[1], out[2] = fx, fy, fz
    out[3] = I[0, 0] * wx + I[0, 1] * wy + I[0, 2] * wz + c[1] * fz - c[2] * fy
    out[4] = I[1, 0] * wx + I[1, 1] * wy + I[1, 2] * wz + c[2] * fx - c[0] * fz
    out[5] = I[2, 0] * wx + I[2, 1] * wy + I[2, 2] * wz + c[0] * fy - c[1] * fx


@jit
def _motion_cross(a, b, out) -> None:
    """out += a x b for motions."""
    out[0] += a[4] * b[2] - a[5] * b[1] + a[1] * b[5] - a[2] * b[4]
    out[1] += a[5] * b[0] - a[3] * b[2] + a[2] * b[3] - a[0] * b[5]
    out[2] += a[3] * b[1] - a[4] * b[0] + a[0] * b[4] - a[1] * b[3]
    out[3] += a[4] * b[5] - a[5] * b[4]
    out[4] += a[5] * b[3] - a[3] * b[5]
    out[5] += a[3] * b[4] - a[4] * b[3]


@jit
def _force_cross(a, f, out) -> None:
    """out += a x* f, a motion acting on a force."""
    out[0] += a[4] * f[2] - a[5] * f[1]
    out[1] += a[5] * f[0] - a[3] * f[2]
    out[2] += a[3] * f[1] - a[4] * f[0]
    out[3] += a[4] * f[5] - a[5] * f[4] + a[1] * f[2] - a[2] * f[1]
    out[4] += a[5] * f[3] - a[3] * f[5] + a[2] * f[0] - a[0] * f[2]
    out[5] += a[3] * f[4] - a[4] * f[3] + a[0] * f[1] - a[1] * f[0]


@jit
def _bias_forces(km, ws, theta_dot, tmp) -> None:
    """ws.tau = C(q, v) v + g(q) with v = T theta_dot (pinocchio's RNEA at zero acceleration).

    Every joint here has a constant motion subspace (c = 0), so
    a_i = X_i a_parent + v_i x (S qd) and f_i = I_i a_i + v_i x* (I_i v_i); the universe
    accelerates up at g instead of gravity pulling down."""
    for j in range(len(km)):
        rec, w = km[j], ws[j]
        for d in range(rec.dofs):
            s = 0.0
            for k in range(theta_dot.shape[0]):
                s += rec.T[d, k] * theta_dot[k]
            w.v[d] = s
        for r in range(6):
            s = 0.0
            for d in range(rec.dofs):
                s += rec.motion[r, d] * w.v[d]
            w.joint_v[r] = s
        par = rec.parent
        if par < 0:
            for i in range(6):
                tmp[i] = 0.0
            _act_inv(w.R, w.p, tmp, w.vel)
            tmp[0], tmp[1], tmp[2] = -rec.gravity[0], -rec.gravity[1], -rec.gravity[2]
            _act_inv(w.R, w.p, tmp, w.acc)
        else:
            _act_inv(w.R, w.p, ws[par].vel, w.vel)
            _act_inv(w.R, w.p, ws[par].acc, w.acc)
        for r in range(6):
            w.vel[r] += w.joint_v[r]
        _motion_cross(w.vel, w.joint_v, w.acc)
        _inertia_times(rec.mass, rec.com, rec.inertia, w.acc, w.force)
        _inertia_times(rec.mass, rec.com, rec.inertia, w.vel, tmp)
        _force_cross(w.vel, tmp, w.force)
    for j in range(len(km) - 1, -1, -1):
        rec, w = km[j], ws[j]
        for d in range(rec.dofs):
            s = 0.0
            for r in range(6):
                s += rec.motion[r, d] * w.force[r]
            w.tau[d] = s
        if rec.parent >= 0:
            _act_force(w.R, w.p, w.force, ws[rec.parent].force, True)


@jit
def _composite_inertias(km, ws) -> None:
    """Each subtree's inertia in its joint's frame (mass, centre of mass, inertia there)."""
    n = len(km)
    for j in range(n):
        rec, w = km[j], ws[j]
        w.c_mass = rec.mass
        for i in range(3):
            w.c_com[i] = rec.com[i]
            for c in range(3):
                w.c_inertia[i, c] = rec.inertia[i, c]
    for j in range(n - 1, -1, -1):
        w, par = ws[j], km[j].parent
        if par < 0:
            continue
        up = ws[par]
        R, RI = w.R, w.rotated
        # the child's subtree in the parent's frame: c' = R c + p, I' = R I R^T
        cx = w.p[0] + R[0, 0] * w.c_com[0] + R[0, 1] * w.c_com[1] + R[0, 2] * w.c_com[2]
        cy = w.p[1] + R[1, 0] * w.c_com[0] + R[1, 1] * w.c_com[1] + R[1, 2] * w.c_com[2]
        cz = w.p[2] + R[2, 0] * w.c_com[0] + R[2, 1] * w.c_com[1] + R[2, 2] * w.c_com[2]
        for i in range(3):
            for k in range(3):
                RI[i, k] = R[i, 0] * w.c_inertia[0, k] + R[i, 1] * w.c_inertia[1, k] + R[i, 2] * w.c_inertia[2, k]
        m1, m2 = up.c_mass, w.c_mass
        m = m1 + m2
        inv = 1.0 / m if m > 0.0 else 0.0
        gx, gy, gz = (m1 * up.c_com[0] + m2 * cx) * inv, (m1 * up.c_com[1] + m2 * cy) * inv, (m1 * up.c_com[2] + m2 * cz) * inv
        a0, a1, a2 = up.c_com[0] - gx, up.c_com[1] - gy, up.c_com[2] - gz  # parallel-axis offsets
        b0, b1, b2 = cx - gx, cy - gy, cz - gz
        aa, bb = a0 * a0 + a1 * a1 + a2 * a2, b0 * b0 + b1 * b1 + b2 * b2
        for i in range(3):
            ai = a0 if i == 0 else (a1 if i == 1 else a2)
            bi = b0 if i == 0 else (b1 if i == 1 else b2)
            for k in range(3):
                ak = a0 if k == 0 else (a1 if k == 1 else a2)
                bk = b0 if k == 0 else (b1 if k == 1 else b2)
                rotated = RI[i, 0] * R[k, 0] + RI[i, 1] * R[k, 1] + RI[i, 2] * R[k, 2]
                eye = 1.0 if i == k else 0.0
                up.c_inertia[i, k] += rotated + m1 * (aa * eye - ai * ak) + m2 * (bb * eye - bi * bk)
        up.c_mass = m
        up.c_com[0], up.c_com[1], up.c_com[2] = gx, gy, gz


@jit
def _mass_matrix(km, ws, M, F, S_col) -> None:
    """M(q) + armature (pinocchio's CRBA): column by column, each joint's F = Ic S carried
    up its chain of parents."""
    _composite_inertias(km, ws)
    for j in range(len(km)):
        rec, w = km[j], ws[j]
        for d in range(rec.dofs):
            col = rec.idx_v + d
            for r in range(6):
                S_col[r] = rec.motion[r, d]
            _inertia_times(w.c_mass, w.c_com, w.c_inertia, S_col, F)
            k = j
            while True:
                rk = km[k]
                for d2 in range(rk.dofs):
                    s = 0.0
                    for r in range(6):
                        s += rk.motion[r, d2] * F[r]
                    M[rk.idx_v + d2, col] = s
                    M[col, rk.idx_v + d2] = s
                if rk.parent < 0:
                    break
                _act_force(ws[k].R, ws[k].p, F, S_col, False)
                for r in range(6):
                    F[r] = S_col[r]
                k = rk.parent
            M[col, col] += rec.armature[d]


@jit
def reduced_terms(km, ws, theta, theta_dot, M_bar, bias, work, with_bias=True) -> None:
    """M_bar = T^T (M + armature) T and bias = T^T (C v + g), v = T theta_dot, in place
    (bias only if asked). work: (nv, nv + 2 N) scratch for M, T and M T."""
    n = bias.shape[0]
    nv = work.shape[0]
    M, T, MT = work[:, :nv], work[:, nv:nv + n], work[:, nv + n:]
    tmp = np.empty(6)
    F = np.empty(6)
    for j in range(len(km)):
        rec = km[j]
        for d in range(rec.dofs):
            for k in range(n):
                T[rec.idx_v + d, k] = rec.T[d, k]
    joint_frames(km, ws, theta)
    _mass_matrix(km, ws, M, F, tmp)
    if with_bias:
        _bias_forces(km, ws, theta_dot, tmp)
        for r in range(n):
            s = 0.0
            for j in range(len(km)):
                for d in range(km[j].dofs):
                    s += km[j].T[d, r] * ws[j].tau[d]
            bias[r] = s
    matmul_into(M, T, MT)
    matmul_into(T.T, MT, M_bar)


@jit
def matmul_into(A, B, out) -> None:
    """out = A B, each entry summed in the order of A's columns (no BLAS: these are a few
    entries, and a call to it costs more than the sums)."""
    rows, inner = A.shape
    cols = B.shape[1]
    for i in range(rows):
        for k in range(cols):
            s = 0.0
            for l in range(inner):
                s += A[i, l] * B[l, k]
            out[i, k] = s


@jit
def cholesky_solve(A, b, L, out) -> None:
    """out = A^-1 b for a symmetric positive definite A (a mass matrix), L as scratch."""
    n = b.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = math.sqrt(s) if i == j else s / L[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@jit
def weighted_pinv_times(J, w_inv, rhs, AW, A, L, x, out) -> None:
    """out = W^-1 J^T (J W^-1 J^T)^-1 rhs, W diagonal (w_inv its inverse's diagonal): the
    smallest weighted theta_dot that moves P_e at rhs. AW, A, L, x: scratch (5x4, 4x4,
    4x4, 4)."""
    m, n = J.shape
    for i in range(n):
        for r in range(m):
            AW[i, r] = w_inv[i] * J[r, i]
    matmul_into(J, AW, A)
    cholesky_solve(A, rhs, L, x)  # J W^-1 J^T is symmetric positive definite where J has full rank
    for i in range(n):
        s = 0.0
        for r in range(m):
            s += AW[i, r] * x[r]
        out[i] = s


class CompiledDynamics:
    """ReducedDynamics' terms, mass_matrix, bias and forward, compiled; one per thread."""

    def __init__(self, robot: MobileManipulator):
        self.robot = robot
        self.table = kernel_model(robot)
        self.scratch = scratch_for(self.table)
        nv = robot.model.nv
        self._full = np.zeros((nv, nv + 2 * N))
        self._M, self._h, self._L = np.zeros((N, N)), np.zeros(N), np.zeros((N, N))

    def terms(self, theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M_bar, C_bar theta_dot + G_bar), fresh arrays."""
        reduced_terms(self.table, self.scratch, np.asarray(theta, dtype=float), np.asarray(theta_dot, dtype=float),
                      self._M, self._h, self._full)
        return self._M.copy(), self._h.copy()

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        return self.terms(theta, np.zeros(N))[0]

    def bias(self, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        return self.terms(theta, theta_dot)[1]

    def inertia_solve(self, theta: np.ndarray, rhs: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = M_bar(theta)^-1 rhs (the acceleration a torque gives), in place."""
        reduced_terms(self.table, self.scratch, np.asarray(theta, dtype=float), self._h, self._M, self._h,
                      self._full, False)
        cholesky_solve(self._M, np.asarray(rhs, dtype=float), self._L, out)
        return out

    def forward(self, theta: np.ndarray, theta_dot: np.ndarray, tau: np.ndarray) -> np.ndarray:
        M, h = self.terms(theta, theta_dot)
        out = np.zeros(N)
        cholesky_solve(M, np.asarray(tau, dtype=float) - h, self._L, out)
        return out
