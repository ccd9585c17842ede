"""The configuration schema: what a robot, its controllers and an experiment are.

Every model is frozen and forbids unknown keys. Units are in the key names, and the
ranges below are wide enough for any lab robot of this kind but narrow enough to catch a
value given in the wrong unit (millimetres for metres, degrees for radians).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BeforeValidator, Field, field_validator, model_validator

from mobets.core.errors import (
    ConfigError as ConfigError,  # defined there (overrides need it too), re-exported
)
from mobets.core.overrides import apply_overrides, override_sources
from mobets.core.schema import (
    N_JOINTS, Frozen, Length, Mass, NonNegative, Offset, Positive, Vec3, Vec4, Vec5, per_joint, read_toml, validate,
)


def _angles(v: tuple[float, ...]) -> tuple[float, ...]:
    if any(abs(x) > 2 * math.pi for x in v):
        raise ValueError("angles are in radians: |value| must be at most 2 pi (is this in degrees?)")
    return v


# --- the robot ---------------------------------------------------------------------------


class PlatformConfig(Frozen):
    mass_kg: Mass
    yaw_inertia_kgm2: Positive
    wheel_radius_m: Annotated[float, Field(gt=0, le=1.0)]
    half_track_m: Annotated[float, Field(gt=0, le=2.0)]
    arm_mount_x_m: Offset
    arm_mount_z_m: Length
    com_x_m: Offset
    com_z_m: Annotated[float, Field(ge=0, le=5.0)]


class WheelConfig(Frozen):
    mass_kg: Mass
    spin_inertia_kgm2: Positive


class ArmConfig(Frozen):
    masses_kg: Vec3
    lengths_m: Vec3
    inertias_kgm2: Vec3
    nominal_posture_rad: Annotated[Vec3, AfterValidator(_angles)]
    lower_limits_rad: Annotated[Vec3, AfterValidator(_angles)]
    upper_limits_rad: Annotated[Vec3, AfterValidator(_angles)]

    @field_validator("masses_kg", "inertias_kgm2")
    @classmethod
    def _positive(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(x <= 0 for x in v):
            raise ValueError("every entry must be > 0")
        return v

    @field_validator("lengths_m")
    @classmethod
    def _lengths(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0 < x <= 5.0 for x in v):
            raise ValueError("link lengths are in metres: every entry must be in (0, 5]")
        return v

    @model_validator(mode="after")
    def _limits(self) -> ArmConfig:
        for i, (lo, nom, hi) in enumerate(
            zip(self.lower_limits_rad, self.nominal_posture_rad, self.upper_limits_rad)
        ):
            if not lo < hi:
                raise ValueError(f"lower_limits_rad[{i}] = {lo} must be below upper_limits_rad[{i}] = {hi}")
            if not lo <= nom <= hi:
                raise ValueError(f"nominal_posture_rad[{i}] = {nom} must lie within the joint limits [{lo}, {hi}]")
        return self


class RobotConfig(Frozen):
    platform: PlatformConfig
    wheel: WheelConfig
    arm: ArmConfig


class ArmActuatorConfig(Frozen):
    torque_constant_nm_per_a: Positive
    current_limit_a: Annotated[float, Field(gt=0, le=20.0)]
    armature_kgm2: NonNegative
    velocity_limit_rad_s: Positive
    counts_per_rev: Annotated[int, Field(gt=0)]
    velocity_unit_rpm: Positive
    unpowered_holding_nm: NonNegative = 0.0  # gear friction holding the joint with torque off (emulator)

    @property
    def torque_limit_nm(self) -> float:
        return self.torque_constant_nm_per_a * self.current_limit_a


class WheelActuatorConfig(Frozen):
    gear_ratio: Annotated[float, Field(gt=0, le=10000.0)]
    encoder_counts_per_motor_rev: Annotated[int, Field(gt=0)]
    motor_torque_constant_nm_per_a: Positive
    current_limit_a: Annotated[float, Field(gt=0, le=50.0)]
    armature_kgm2: NonNegative
    velocity_limit_rad_s: Positive
    velocity_window_s: Annotated[float, Field(gt=0, le=1.0)]
    unpowered_holding_nm: NonNegative = 0.0  # gear friction holding the wheel with the board disabled (emulator)

    @property
    def torque_limit_nm(self) -> float:
        return self.motor_torque_constant_nm_per_a * self.current_limit_a * self.gear_ratio

    @property
    def counts_per_wheel_rev(self) -> float:
        return self.encoder_counts_per_motor_rev * self.gear_ratio


class ActuatorsConfig(Frozen):
    arm: ArmActuatorConfig
    wheel: WheelActuatorConfig


# --- control -----------------------------------------------------------------------------

def _gain_input(v: Any) -> tuple[float, ...]:
    """One number for every joint, or one per joint; nothing else (one clear error)."""
    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if number(v):
        return per_joint(float(v))
    if isinstance(v, (list, tuple)):
        if len(v) != N_JOINTS:
            raise ValueError(f"needs exactly {N_JOINTS} numbers, got {len(v)} (one per joint, or a single number for all)")
        if all(number(x) for x in v):
            return per_joint(tuple(v))
    raise ValueError(f"must be a valid number, or a list of {N_JOINTS} numbers (one per joint)")


Gain = Annotated[tuple[float, ...], BeforeValidator(_gain_input)]


class ControllerConfig(Frozen):
    sigma1: Annotated[float, Field(allow_inf_nan=False)]
    sigma2: Annotated[float, Field(allow_inf_nan=False)]
    k1: Gain
    k2: Gain
    k3: Gain
    k4: Gain
    boundary_layer: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    saturate: bool = True
    discretization: Literal["implicit", "explicit"] = "implicit"
    # the implicit e2 term's horizon in control steps (core/control/nftsm.py): 1 is the paper's
    # law's deadbeat over the period; loop.hold_aware stretches it after torques held longer
    implicit_horizon_steps: Annotated[float, Field(ge=1, le=20, allow_inf_nan=False)] = 1.0
    # 1: e1 from the raw encoder count (the paper); below 1, from a position finer than a
    # count, blended from the count and the measured velocity (core/control/position.py)
    count_weight: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 1.0

    @field_validator("k1", "k2", "k3", "k4")
    @classmethod
    def _positive_gain(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        gains = v
        if any(not (math.isfinite(k) and k > 0) for k in gains):
            raise ValueError("must be > 0 on every joint (paper, eqs. 16 and 20)")
        return gains

    @field_validator("sigma2")
    @classmethod
    def _sigma2(cls, v: float) -> float:
        if not 1.0 < v < 2.0:
            raise ValueError("must satisfy 1 < sigma2 < 2 (paper, eq. 16)")
        return v

    @model_validator(mode="after")
    def _sigma_order(self) -> ControllerConfig:
        if not self.sigma1 > self.sigma2:
            raise ValueError(
                f"sigma1 = {self.sigma1} must be greater than sigma2 = {self.sigma2} (paper, eq. 16)"
            )
        return self


class EsoConfig(Frozen):
    w0: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    delta: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    alpha1: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]
    alpha2: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]


class TrajectoryConfig(Frozen):
    start: Vec4
    end: Vec4
    duration_s: Annotated[float, Field(gt=0, le=3600.0)]
    timing: Literal["quintic"] = "quintic"
    # 1/s: theta_d corrected online from the odometry pose (loop/pose_feedback.py); 0: off
    pose_feedback_gain: Annotated[float, Field(ge=0, le=50.0)] = 10.0

    @field_validator("start", "end")
    @classmethod
    def _phi_in_radians(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if abs(v[3]) > 2 * math.pi:
            raise ValueError("phi (the 4th entry) is in radians: |phi| must be at most 2 pi")
        return v


class InitialOffsetConfig(Frozen):
    theta_rad: Annotated[Vec5, AfterValidator(_angles)]


class LoopConfig(Frozen):
    rate_hz: Annotated[float, Field(gt=0, le=20000.0, allow_inf_nan=False)]
    spin_us: Annotated[float, Field(ge=0, le=10000)] = 100.0  # sleep until this long before a deadline, then spin
    max_consecutive_failures: Annotated[int, Field(ge=1)] = 10  # failed reads in a row before a safe stop
    max_stale_ms: Annotated[float, Field(gt=0)] = 100.0  # time without a good read before a safe stop
    # a real-time run that skipped more of its deadlines ends as an overrun (exit 8): it
    # tracked the host's stalls, not the controller (mobets/run/deadlines.py)
    max_missed_fraction: Annotated[float, Field(ge=0, le=1)] = 0.05
    # ... or more of a second's: a burst the whole run's budget hides (the worst second)
    max_missed_fraction_second: Annotated[float, Field(ge=0, le=1)] = 0.10
    # --against-lockstep: real time's RMS after convergence at most this many times its
    # lock-step twin's, or the run ends off lock-step (exit 9; mobets/run/lockstep_twin.py)
    max_rms_over_lockstep: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.5
    start_tolerance_rad: Annotated[float, Field(gt=0, le=6.3)] = 0.3  # farther from theta_d(0): drive there first
    approach_rate_rad_s: Annotated[float, Field(gt=0, le=6.0)] = 1.0  # peak joint rate while driving there
    # move the measurements and the reference on to when the torque acts (docs/controllers.md)
    compensate_latency: bool = True
    # after a torque held longer than a period, the law's implicit horizon grows past it (loop/hold.py)
    hold_aware: bool = True


class SimulationConfig(Frozen):
    plant_max_step_s: Annotated[float, Field(gt=0, le=0.01)]
    scenario: str


class DynamixelBusConfig(Frozen):
    """The arm's servo bus and how each servo is mounted on its joint."""

    protocol: Literal[1, 2] = 2
    baud: Annotated[int, Field(gt=0, le=4_500_000)] = 1_000_000
    ids: tuple[int, int, int] = (1, 2, 3)
    zero_counts: tuple[int, int, int] = (2048, 2048, 2048)
    directions: tuple[Literal[-1, 1], Literal[-1, 1], Literal[-1, 1]] = (1, 1, 1)
    # Protocol 2.0's Bus Watchdog(98): a servo that hears no instruction for this long stops
    # by itself (a killed or hung host). 20 ms steps up to 2540; 0 leaves it off. P1 has none.
    bus_watchdog_ms: Annotated[int, Field(ge=0, le=2540, multiple_of=20)] = 100

    @field_validator("ids")
    @classmethod
    def _ids(cls, v: tuple[int, int, int]) -> tuple[int, int, int]:
        if len(set(v)) != 3 or any(not 0 <= i <= 252 for i in v):
            raise ValueError("needs three different servo IDs in 0..252")
        return v


class CanBusConfig(Frozen):
    """The wheel boards' CAN bus (docs/wheel-protocol.md)."""

    bitrate: Annotated[int, Field(gt=0, le=1_000_000)] = 1_000_000
    nodes: tuple[int, int] = (1, 2)  # right, left

    @field_validator("nodes")
    @classmethod
    def _nodes(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] == v[1] or any(not 1 <= n <= 127 for n in v):
            raise ValueError("needs two different board nodes in 1..127")
        return v


class MetricsConfig(Frozen):
    convergence_threshold_mm: Positive = 1.0


class EmulatorConfig(Frozen):
    """The emulated robot in real time (`mobets run --emulate`)."""

    # past this lag behind the wall clock (of the oldest state a device answered the host
    # with) the run is no longer a real-time test: it stops
    max_lag_ms: Annotated[float, Field(gt=0, allow_inf_nan=True)] = 5.0


class MobetsConfig(Frozen):
    robot: RobotConfig
    actuators: ActuatorsConfig
    controller: ControllerConfig
    eso: EsoConfig
    trajectory: TrajectoryConfig
    initial_offset: InitialOffsetConfig
    loop: LoopConfig
    simulation: SimulationConfig
    metrics: MetricsConfig = MetricsConfig()
    dynamixel: DynamixelBusConfig = DynamixelBusConfig()
    can: CanBusConfig = CanBusConfig()
    emulator: EmulatorConfig = EmulatorConfig()

    @model_validator(mode="after")
    def _path_height_reachable(self) -> MobetsConfig:
        # A necessary condition the IK can state plainly; the IK checks the rest.
        arm = self.robot.arm
        shoulder = self.robot.platform.arm_mount_z_m + arm.lengths_m[0]
        reach = arm.lengths_m[1] + arm.lengths_m[2]
        for key, p in (("start", self.trajectory.start), ("end", self.trajectory.end)):
            if not shoulder - reach < p[2] < shoulder + reach:
                raise ValueError(
                    f"trajectory.{key} Z = {p[2]} m is out of the arm's reach: Z must lie in "
                    f"({shoulder - reach:.3f}, {shoulder + reach:.3f}) m for this geometry"
                )
        return self

    @property
    def joint_torque_limits(self) -> tuple[float, ...]:
        w, a = self.actuators.wheel.torque_limit_nm, self.actuators.arm.torque_limit_nm
        return (w, w, a, a, a)


# --- loading -----------------------------------------------------------------------------


def parse_config(data: dict, source: str = "config", overrides: dict[str, str] | None = None) -> MobetsConfig:
    """overrides: key -> the `--set KEY=VALUE` that put it in data, for the messages."""
    return validate(MobetsConfig, data, source, overrides)


def _configs_folder() -> Path:
    """configs/: beside the package in the source tree, inside it once installed (the
    wheel maps it to mobets/configs: pyproject's package-dir)."""
    package = Path(__file__).resolve().parents[1]  # mobets/, this file being mobets/core/config.py
    installed = package / "configs"
    return installed if installed.is_dir() else package.parent / "configs"


DEFAULT_CONFIG = _configs_folder() / "mobets.toml"


def load_config(path: str | Path | None = None, overrides: tuple[str, ...] = ()) -> MobetsConfig:
    """The configuration at path (the shipped one by default), with `--set` overrides."""

    path = Path(path) if path is not None else DEFAULT_CONFIG
    data = apply_overrides(read_toml(path), overrides)
    return parse_config(data, str(path), override_sources(overrides))
