"""`mobets jog`: one joint (an arm joint or a wheel) to a target, by hand, on the drivers
`run` uses.

The joint follows a minimum-jerk profile at the speed asked for; every other joint is held
where it stood (an arm left limp would fall), all by computed torque on the nominal model
(core/control/jog.py) at a low torque limit. The jog ends once the joint has stayed within
one encoder count of its target for a while, or fails when it does not within its time.
Every motor is switched off at the end and on every way out (RobotHardware.close).
A target outside the joint's configured limits is refused before anything moves.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.control.jog import JogGains, jog_torque, min_jerk, profile_duration
from mobets.core.model import nominal_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.hardware import RobotHardware

from mobets.timeseries import JOINTS  # theta's order: the right and left wheels, the arm's joints 1-3
SETTLED_S = 0.2  # within a count this long: arrived
SETTLE_LIMIT_S = 3.0  # after the profile's end, at most this long to arrive


@dataclass(frozen=True)
class JogRequest:
    joint: str  # one of JOINTS
    to_rad: float | None = None
    by_rad: float | None = None
    speed_rad_s: float = 0.3
    torque_fraction: float = 0.3  # of each joint's torque limit
    rate_hz: float = 100.0

    @property
    def index(self) -> int:
        return JOINTS.index(self.joint)


@dataclass(frozen=True)
class JogResult:
    joint: str
    start_rad: float
    target_rad: float
    final_rad: float
    count_rad: float
    seconds: float
    arrived: bool

    @property
    def error_counts(self) -> float:
        return abs(self.final_rad - self.target_rad) / self.count_rad

    def as_dict(self) -> dict:
        return asdict(self) | {"error_counts": self.error_counts}


def count_rad(cfg: MobetsConfig, k: int) -> float:
    """One encoder count of joint k, in rad."""
    if k >= 2:
        return 2 * math.pi / cfg.actuators.arm.counts_per_rev
    wheel = cfg.actuators.wheel
    return 2 * math.pi / (wheel.encoder_counts_per_motor_rev * wheel.gear_ratio)


def target_of(cfg: MobetsConfig, req: JogRequest, start: float) -> float:
    """The target; ValueError outside an arm joint's configured limits."""
    target = req.to_rad if req.to_rad is not None else start + req.by_rad
    if req.index >= 2:
        arm = cfg.robot.arm
        lo, hi = arm.lower_limits_rad[req.index - 2], arm.upper_limits_rad[req.index - 2]
        if not lo <= target <= hi:
            raise ValueError(f"joint {req.joint}: {target:+.3f} rad is outside its limits [{lo:g}, {hi:g}] "
                             "(robot.arm.lower_limits_rad / upper_limits_rad)")
    return target


def jog(cfg: MobetsConfig, port: str, can_spec: str, req: JogRequest,
        progress: Callable[[float, float], None] | None = None) -> JogResult:
    interface, _, channel = can_spec.partition(":")
    hw = RobotHardware(cfg, port, interface, channel, rate_hz=req.rate_hz)
    try:
        hw.configure()
        # the target is checked on a read before any motor is enabled
        target = target_of(cfg, req, float(hw.read(0.0, 1.0 / req.rate_hz).theta[req.index]))
        start = hw.activate().theta.copy()
        target = target_of(cfg, req, float(start[req.index]))  # --by: from where it stood when enabled
        return _follow(cfg, hw, req, start, target, progress)
    finally:
        hw.close()  # every motor off, whatever ended the jog


def _follow(cfg: MobetsConfig, hw: RobotHardware, req: JogRequest, start: np.ndarray, target: float,
            progress: Callable[[float, float], None] | None) -> JogResult:
    k, dt = req.index, 1.0 / req.rate_hz
    dynamics, gains = ReducedDynamics(nominal_robot(cfg)), JogGains()
    limit = req.torque_fraction * np.array(cfg.joint_torque_limits)
    duration = profile_duration(target - start[k], req.speed_rad_s)
    one_count = count_rad(cfg, k)
    desired, desired_rate, accel, integral = start.copy(), np.zeros(5), np.zeros(5), np.zeros(5)
    t0 = time.monotonic()
    within_since: float | None = None
    t = 0.0
    while t < duration + SETTLE_LIMIT_S:
        t = time.monotonic() - t0
        desired[k], desired_rate[k], accel[k] = min_jerk(t, duration, float(start[k]), target)
        m = hw.read(t, dt)
        if m.ok:
            error = desired - m.theta
            # Integral action once the profile has ended (and on the held joints): friction
            # makes a moving joint lag its profile, which summed up would overshoot the target.
            integral += error * dt
            if t < duration:
                integral[k] = 0.0
            hw.write(t, dt, jog_torque(dynamics.mass_matrix(m.theta), dynamics.gravity(m.theta), error,
                                       desired_rate - m.theta_dot, accel, integral, gains, limit))
            if t >= duration and abs(target - m.theta[k]) <= one_count:
                within_since = t if within_since is None else within_since
                if t - within_since >= SETTLED_S:
                    return JogResult(req.joint, float(start[k]), target, float(m.theta[k]), one_count, t, True)
            else:
                within_since = None
            if progress is not None:
                progress(t, float(m.theta[k]))
        time.sleep(max(0.0, t0 + (math.floor(t / dt) + 1) * dt - time.monotonic()))
    final = float(hw.read(t, dt).theta[k])
    return JogResult(req.joint, float(start[k]), target, final, one_count, t, False)


def describe(r: JogResult) -> str:
    return (f"joint {r.joint}: {r.start_rad:+.4f} -> {r.final_rad:+.4f} rad (target {r.target_rad:+.4f}, "
            f"{r.error_counts:.1f} counts off) in {r.seconds:.2f} s; every motor off")
