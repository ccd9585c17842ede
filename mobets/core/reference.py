"""The reference: the end-effector path P_s -> P_f, and theta_d by inverse kinematics.

The path is a straight segment in [X, Y, Z, phi] timed by the quintic 10 s^3 - 15 s^4 + 6 s^5,
which is C2 with zero velocity and acceleration at both ends.

theta_d comes from closed-loop inverse kinematics on the wheel and arm rates, so the
platform can only move as its wheels let it (non-holonomy by construction):
  theta_dot = J# (P_d_dot + K (P_d - P_e)) + (I - J# J) z,
with J# the pseudo-inverse of J weighted to make arm motion costly (the platform covers
the distance, the arm keeps its posture) and z pulling the arm towards its nominal
posture in the remaining redundant direction, only while the path moves. The state (pose, theta) is integrated
with RK4 on a fine grid; theta_dd at each node is the derivative of that vector field
along its own flow. Between nodes a quintic Hermite interpolant of (value, rate,
acceleration) gives every control rate a C2 reference that agrees with itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobets.core.config import ConfigError, MobetsConfig
from mobets.core.model.compiled import invalidate_cache_of, jit, weighted_pinv_times
from mobets.core.model.kinematics import Kinematics
from mobets.core.model.multibody import MobileManipulator

invalidate_cache_of(__file__, __name__)  # the pseudo-inverse is compiled into this module's cache

IK_GAIN = 20.0  # 1/s: pulls numerical drift back onto the path
POSTURE_GAIN = 2.0  # 1/s
ARM_WEIGHT = 50.0  # cost of an arm rad/s against a wheel rad/s
NODE_STEP_S = 0.002
QUINTIC_PEAK_RATE = 1.875  # the timing law's largest ds/ds, at mid-path


def quintic(s: np.ndarray | float) -> tuple:
    """Timing law and its first two derivatives with respect to s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        30 * s**2 - 60 * s**3 + 30 * s**4,
        60 * s - 180 * s**2 + 120 * s**3,
    )


@dataclass(frozen=True)
class Path:
    start: np.ndarray
    end: np.ndarray
    duration: float

    def at(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """P_d, P_d_dot, P_d_ddot at time(s) t; the path holds P_f after its duration."""
        t = np.asarray(t, dtype=float)
        s, ds, dds = quintic(t / self.duration)
        inside = (t >= 0) & (t <= self.duration)
        ds, dds = np.where(inside, ds, 0.0), np.where(inside, dds, 0.0)
        d = self.end - self.start
        P = self.start + np.multiply.outer(s, d)
        Pd = np.multiply.outer(ds / self.duration, d)
        Pdd = np.multiply.outer(dds / self.duration**2, d)
        return P, Pd, Pdd


@dataclass(frozen=True)
class ReferenceSamples:
    """The reference at a set of times: arrays with one row per time."""

    t: np.ndarray
    theta: np.ndarray  # (n, 5)
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    pose: np.ndarray  # (n, 3): platform x_v, y_v, phi_v
    P: np.ndarray  # (n, 4): desired end-effector pose


def _hermite5(h: float, u: np.ndarray):
    """Quintic Hermite basis at u in [0, 1] for value, h*rate, h^2*acceleration."""
    u2, u3, u4, u5 = u * u, u**3, u**4, u**5
    h00 = 1 - 10 * u3 + 15 * u4 - 6 * u5
    h01 = 10 * u3 - 15 * u4 + 6 * u5
    h10 = u - 6 * u3 + 8 * u4 - 3 * u5
    h11 = -4 * u3 + 7 * u4 - 3 * u5
    h20 = 0.5 * (u2 - 3 * u3 + 3 * u4 - u5)
    h21 = 0.5 * (u3 - 2 * u4 + u5)
    return (h00, h01, h10 * h, h11 * h, h20 * h * h, h21 * h * h)


def _hermite5_derivatives(h: float, u: np.ndarray):
    d00 = (-30 * u**2 + 60 * u**3 - 30 * u**4) / h
    d10 = 1 - 18 * u**2 + 32 * u**3 - 15 * u**4
    d11 = -12 * u**2 + 28 * u**3 - 15 * u**4
    d20 = 0.5 * (2 * u - 9 * u**2 + 12 * u**3 - 5 * u**4) * h
    d21 = 0.5 * (3 * u**2 - 8 * u**3 + 5 * u**4) * h
    e00 = (-60 * u + 180 * u**2 - 120 * u**3) / h**2
    e10 = (-36 * u + 96 * u**2 - 60 * u**3) / h
    e11 = (-24 * u + 84 * u**2 - 60 * u**3) / h
    e20 = 0.5 * (2 - 18 * u + 36 * u**2 - 20 * u**3)
    e21 = 0.5 * (6 * u - 24 * u**2 + 20 * u**3)
    return (d00, -d00, d10, d11, d20, d21), (e00, -e00, e10, e11, e20, e21)


class Reference:
    """theta_d(t) and the platform's desired pose, precomputed on a grid of nodes."""

    def __init__(self, t: np.ndarray, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray, path: Path):
        self.t, self.x, self.xd, self.xdd, self.path = t, x, xd, xdd, path
        self.step = float(t[1] - t[0])

    def sample(self, times: np.ndarray) -> ReferenceSamples:
        times = np.atleast_1d(np.asarray(times, dtype=float))
        tc = np.clip(times, self.t[0], self.t[-1])
        k = np.minimum(((tc - self.t[0]) / self.step).astype(int), len(self.t) - 2)
        u = ((tc - self.t[k]) / self.step)[:, None]
        h = self.step
        x0, x1, v0, v1, a0, a1 = self.x[k], self.x[k + 1], self.xd[k], self.xd[k + 1], self.xdd[k], self.xdd[k + 1]
        b = _hermite5(h, u)
        pos = b[0] * x0 + b[1] * x1 + b[2] * v0 + b[3] * v1 + b[4] * a0 + b[5] * a1
        d, e = _hermite5_derivatives(h, u)
        vel = d[0] * x0 + d[1] * x1 + d[2] * v0 + d[3] * v1 + d[4] * a0 + d[5] * a1
        acc = e[0] * x0 + e[1] * x1 + e[2] * v0 + e[3] * v1 + e[4] * a0 + e[5] * a1
        beyond = ((times > self.t[-1]) | (times < self.t[0]))[:, None]  # at rest outside the nodes
        vel, acc = np.where(beyond, 0.0, vel), np.where(beyond, 0.0, acc)
        P, _, _ = self.path.at(times)
        return ReferenceSamples(times, pos[:, 3:], vel[:, 3:], acc[:, 3:], pos[:, :3], P)

    @property
    def initial_theta(self) -> np.ndarray:
        return self.x[0, 3:].copy()

    @property
    def initial_pose(self) -> np.ndarray:
        return self.x[0, :3].copy()


class _Clik:
    """The closed-loop IK vector field on the state x = [x_v, y_v, phi_v, theta(5)].

    Evaluated ~8 times per 2 ms node (RK4, the node's rate, its central difference):
    40,000 times for a 10 s path, so the field's arithmetic is compiled (_clik_rate) and
    only the tool frame's call is left in Python; numpy's inv and products took ~250 µs an
    evaluation on the project's VM, ten seconds and more for one reference."""

    def __init__(self, robot: MobileManipulator, path: Path, nominal_arm: np.ndarray):
        self.robot, self.path = robot, path
        self.kin = Kinematics(robot)
        self.nominal_arm = np.asarray(nominal_arm, dtype=float)
        self.w_inv = np.array([1.0, 1.0, 1 / ARM_WEIGHT, 1 / ARM_WEIGHT, 1 / ARM_WEIGHT])  # W^-1's diagonal
        self._path = np.concatenate([path.start, path.end, [path.duration]]).astype(float)
        self._wheels = np.array([robot.wheel_radius, robot.half_track], dtype=float)
        self._work = (np.zeros(4), np.zeros(5), np.zeros((5, 4)), np.zeros((4, 4)), np.zeros((4, 4)), np.zeros(4))

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        P, J = self.kin.ee_pose_and_jacobian(x[:3], x[3:])
        xdot = np.empty(8)
        _clik_rate(P, J, x, float(t), self._path, self.nominal_arm, self.w_inv, self._wheels, *self._work, xdot)
        return xdot

    def rate_of_change(self, t: float, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        """d/dt of the field along its own flow: the reference's acceleration.

        A central difference inside the path. At and beyond its ends the path is at rest
        and the posture pull is off, so the acceleration is zero there; a difference
        across an end would see t^2 on one side and 0 on the other, an O(eps) error."""
        if t <= 0.0 or t >= self.path.duration:
            return np.zeros_like(x)
        f = self(t, x)
        return (self(t + eps, x + eps * f) - self(t - eps, x - eps * f)) / (2 * eps)


@jit
def _timing_at(s):
    """quintic's s and ds at one s (clipped to [0, 1]): its twin for the compiled field."""
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4


@jit
def _clik_rate(P, J, x, t, path, nominal_arm, w_inv, wheels, v, z, AW, A, L, y, out) -> None:
    """out = the field at (t, x), given P_e and J there; path = [P_s, P_f, duration],
    wheels = [radius, half track]; v, z, AW, A, L, y: scratch.

      theta_dot = J# (P_d_dot + K (P_d - P_e)) + (I - J# J) z = z + J# (P_d_dot + K e - J z)

    The posture pull z fades in and out with the path's own speed profile, so the
    reference starts and ends at rest instead of reconfiguring around a still tool."""
    duration = path[8]
    s, ds = _timing_at(t / duration)
    rate = ds / duration if 0.0 <= t <= duration else 0.0  # the path holds P_f after its end
    pull = -(POSTURE_GAIN * ds / QUINTIC_PEAK_RATE)
    z[0] = z[1] = 0.0
    for j in range(3):
        z[2 + j] = pull * (x[5 + j] - nominal_arm[j])
    for i in range(4):
        d = path[4 + i] - path[i]
        err = path[i] + s * d - P[i]
        if i == 3:
            err = (err + math.pi) % (2 * math.pi) - math.pi
        Jz = 0.0
        for k in range(5):
            Jz += J[i, k] * z[k]
        v[i] = rate * d + IK_GAIN * err - Jz
    theta_dot = out[3:]
    weighted_pinv_times(J, w_inv, v, AW, A, L, y, theta_dot)
    for k in range(5):
        theta_dot[k] += z[k]
    r, half_track = wheels[0], wheels[1]
    speed, turn = r / 2 * (theta_dot[0] + theta_dot[1]), r / (2 * half_track) * (theta_dot[0] - theta_dot[1])
    out[0], out[1], out[2] = speed * math.cos(x[2]), speed * math.sin(x[2]), turn


def _initial_state(robot: MobileManipulator, path: Path, nominal_arm: np.ndarray) -> np.ndarray:
    """Place the platform and solve the arm's pitch so that P_e = P_s.

    Joint 1 and 3 sit at their nominal angles, the platform's heading makes phi right, and
    Newton solves x_v, y_v and theta_2 for X, Y and Z.
    """
    kin = Kinematics(robot)
    Ps = path.start
    theta = np.zeros(5)
    theta[2:] = nominal_arm
    pose = np.array([Ps[0], Ps[1], Ps[3] - nominal_arm[0]])
    for _ in range(50):
        P, J = kin.ee_pose_and_jacobian(pose, theta)
        r = Ps[:3] - P[:3]
        if np.linalg.norm(r) < 1e-12:
            break
        # Sensitivities of X, Y, Z to x_v, y_v (holonomic placement) and theta_2.
        A = np.zeros((3, 3))
        A[0, 0] = A[1, 1] = 1.0
        A[:, 2] = J[:3, 3]
        try:
            step = np.linalg.solve(A, r)
        except np.linalg.LinAlgError:
            break
        pose[:2] += step[:2]
        theta[3] += step[2]
    P = kin.ee_pose(pose, theta)
    if np.linalg.norm(Ps[:3] - P[:3]) > 1e-9:
        raise ConfigError(
            f"trajectory.start = {list(map(float, Ps))}: the arm cannot reach it with joints 1 and 3 "
            f"at robot.arm.nominal_posture_rad = {list(map(float, nominal_arm))}; change either"
        )
    return np.concatenate([pose, theta])


def path_from_config(cfg: MobetsConfig) -> Path:
    tr = cfg.trajectory
    return Path(np.array(tr.start, dtype=float), np.array(tr.end, dtype=float), tr.duration_s)


def start_of_path(cfg: MobetsConfig, robot: MobileManipulator) -> tuple[np.ndarray, np.ndarray]:
    """(platform pose, theta) where the reference starts, without building the rest of it."""
    x = _initial_state(robot, path_from_config(cfg), np.array(cfg.robot.arm.nominal_posture_rad, dtype=float))
    return x[:3], x[3:]


def build_reference(cfg: MobetsConfig, robot: MobileManipulator, horizon_s: float | None = None) -> Reference:
    """theta_d on nodes NODE_STEP_S apart, up to the later of the path's end and horizon_s."""
    tr = cfg.trajectory
    path = path_from_config(cfg)
    nominal_arm = np.array(cfg.robot.arm.nominal_posture_rad, dtype=float)
    field = _Clik(robot, path, nominal_arm)
    # Past the path's end the tool is at rest and the posture pull is off: the field holds
    # the state where it is (to the IK's residual, ~1e-9). So it is integrated to the end
    # only, and held from there; a 60 s run's reference took minutes to integrate.
    n = int(math.ceil(tr.duration_s / NODE_STEP_S)) + 2
    t = np.arange(n) * NODE_STEP_S
    x = np.empty((n, 8))
    x[0] = _initial_state(robot, path, nominal_arm)
    h = NODE_STEP_S
    for k in range(n - 1):
        tk, xk = t[k], x[k]
        k1 = field(tk, xk)
        k2 = field(tk + h / 2, xk + h / 2 * k1)
        k3 = field(tk + h / 2, xk + h / 2 * k2)
        k4 = field(tk + h, xk + h * k3)
        x[k + 1] = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    xd = np.array([field(tk, xk) for tk, xk in zip(t, x)])
    xdd = np.array([field.rate_of_change(tk, xk) for tk, xk in zip(t, x)])
    arm = x[:, 5:]
    below, above = arm < robot.lower[2:], arm > robot.upper[2:]
    if below.any() or above.any():
        k, j = np.argwhere(below | above)[0]
        raise ConfigError(
            f"trajectory: joint {j + 1} leaves its limits at t = {t[k]:.2f} s "
            f"({arm[k, j]:.3f} rad, limits [{robot.lower[2 + j]}, {robot.upper[2 + j]}]); "
            "the path is not reachable with robot.arm limits as configured"
        )
    kin = Kinematics(robot)
    worst = max(np.linalg.norm(kin.ee_pose(xk[:3], xk[3:])[:3] - path.at(tk)[0][:3]) for tk, xk in zip(t[::50], x[::50]))
    if worst > 1e-5:
        raise ConfigError(f"trajectory: inverse kinematics cannot follow the path (error {worst * 1e3:.3f} mm); "
                          "it passes too close to a singular posture or too fast for the platform")
    return Reference(*_held_to(max(tr.duration_s, horizon_s or 0.0), t, x, xd, xdd), path)


def _held_to(end: float, t: np.ndarray, x: np.ndarray, xd: np.ndarray, xdd: np.ndarray):
    """The nodes on to `end`: the last state held, at rest."""
    n = int(math.ceil(end / NODE_STEP_S)) + 2
    if n <= len(t):
        return t, x, xd, xdd
    extra = n - len(t)
    rest = np.zeros((extra, x.shape[1]))
    return (np.arange(n) * NODE_STEP_S, np.vstack([x, np.repeat(x[-1:], extra, axis=0)]),
            np.vstack([xd, rest]), np.vstack([xdd, rest]))


def end_of_run(duration_s: float, path_s: float) -> str:
    """Why a run that ran its course stopped, for its exit reason: at the trajectory's end,
    before it (a --duration shorter than the path), or after holding its end a while."""
    if math.isclose(duration_s, path_s, rel_tol=0.0, abs_tol=1e-9):
        return "end of the trajectory"
    if duration_s < path_s:
        return f"end of the run's {duration_s:g} s (--duration), before the trajectory's end at {path_s:g} s"
    return f"end of the run's {duration_s:g} s, the trajectory's end held since {path_s:g} s"

