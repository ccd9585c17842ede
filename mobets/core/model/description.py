"""The robot as data: links, joints and inertias, the single source of model and URDF.

Frames: x forward, y left, z up. The platform's origin is the midpoint of the driving
axle on the ground, which is the point the non-holonomic constraint applies to (it cannot
move sideways). The arm stands on the platform; joint 1 turns about z, joints 2 and 3
pitch about -y, so a positive angle lifts the link.
"""

from __future__ import annotations

from dataclasses import dataclass

from mobets.core.config import ActuatorsConfig, RobotConfig
from mobets.core.scenario import ParameterErrors

WHEEL_JOINTS = ("right_wheel_joint", "left_wheel_joint")
ARM_JOINTS = ("arm_joint_1", "arm_joint_2", "arm_joint_3")
ACTUATED_JOINTS = WHEEL_JOINTS + ARM_JOINTS  # the order of theta
TOOL_FRAME = "tool"

# The paper gives one inertia per link: its moment about the joint axis through the
# centre of mass. The other principal moments do not enter the planar-plus-pitch motion
# much; we take the same value across the link and a tenth of it along a link's length.
AXIAL_FRACTION = 0.1


@dataclass(frozen=True)
class Inertial:
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]  # principal moments ixx, iyy, izz at the COM


@dataclass(frozen=True)
class Visual:
    shape: str  # "box" | "cylinder"
    size: tuple[float, ...]  # box: x, y, z; cylinder: radius, length
    origin_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    origin_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)


@dataclass(frozen=True)
class Link:
    name: str
    inertial: Inertial | None
    visual: Visual | None = None


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # "continuous" | "revolute" | "fixed"
    parent: str
    child: str
    origin_xyz: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    limits: tuple[float, float] | None = None
    effort: float = 0.0
    velocity: float = 0.0
    armature: float = 0.0


@dataclass(frozen=True)
class RobotDescription:
    name: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    wheel_radius: float
    half_track: float
    root_link: str = "base_link"


def describe_robot(
    robot: RobotConfig,
    actuators: ActuatorsConfig,
    errors: ParameterErrors | None = None,
    payload_kg: float = 0.0,
    name: str = "mob_ets",
) -> RobotDescription:
    """The nominal robot, or a "true" one with the scenario's parameter errors and payload."""
    errors = errors or ParameterErrors()
    links: list[Link] = []
    joints: list[Joint] = []
    for part in (_platform(robot, actuators, errors), _arm(robot, actuators, errors), _tool(robot, payload_kg)):
        links += part[0]
        joints += part[1]
    p = robot.platform
    return RobotDescription(name, tuple(links), tuple(joints), p.wheel_radius_m, p.half_track_m)


def _platform(robot: RobotConfig, actuators: ActuatorsConfig, errors: ParameterErrors) -> tuple[list, list]:
    """The base and its two wheels."""
    p, w, wheel_act = robot.platform, robot.wheel, actuators.wheel
    r, l = p.wheel_radius_m, p.half_track_m
    m_v = p.mass_kg * errors.platform_mass_scale
    i_v = p.yaw_inertia_kgm2 * errors.platform_inertia_scale
    links = [
        Link(
            "base_link",
            Inertial(m_v, (p.com_x_m, 0.0, p.com_z_m), (i_v, i_v, i_v)),
            Visual("box", (0.30, 2 * l - 0.03, 0.08), (p.com_x_m, 0.0, p.com_z_m), color=(0.2, 0.3, 0.5, 1.0)),
        )
    ]
    joints: list[Joint] = []
    for jname, side, y in (("right_wheel_joint", "right", -l), ("left_wheel_joint", "left", l)):
        k = 0 if side == "right" else 1
        i_spin = w.spin_inertia_kgm2
        links.append(
            Link(
                f"{side}_wheel",
                Inertial(w.mass_kg, (0.0, 0.0, 0.0), (i_spin / 2, i_spin, i_spin / 2)),
                Visual("cylinder", (r, 0.025), origin_rpy=(1.5707963267948966, 0.0, 0.0), color=(0.1, 0.1, 0.1, 1.0)),
            )
        )
        joints.append(
            Joint(
                jname, "continuous", "base_link", f"{side}_wheel", (0.0, y, r), (0.0, 1.0, 0.0),
                effort=wheel_act.torque_limit_nm, velocity=wheel_act.velocity_limit_rad_s,
                armature=wheel_act.armature_kgm2 * errors.armature_scale[k],
            )
        )
    return links, joints


def _arm(robot: RobotConfig, actuators: ActuatorsConfig, errors: ParameterErrors) -> tuple[list, list]:
    """The arm's three links: a vertical one on the base, two horizontal at zero angle."""
    p, a, arm_act = robot.platform, robot.arm, actuators.arm
    parents = ("base_link", "arm_link_1", "arm_link_2")
    origins = (
        (p.arm_mount_x_m, 0.0, p.arm_mount_z_m),
        (0.0, 0.0, a.lengths_m[0]),
        (a.lengths_m[1], 0.0, 0.0),
    )
    axes = ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (0.0, -1.0, 0.0))
    links, joints = [], []
    for i in range(3):
        length = a.lengths_m[i]
        mass = a.masses_kg[i] * errors.link_mass_scale[i]
        inertia = a.inertias_kgm2[i] * errors.link_inertia_scale[i]
        if i == 0:  # vertical link: its own axis is the joint axis
            com, moments = (0.0, 0.0, length / 2), (inertia, inertia, inertia)
            vis = Visual("cylinder", (0.02, length), (0.0, 0.0, length / 2), color=(0.8, 0.5, 0.1, 1.0))
        else:  # horizontal at zero angle, along x
            com, moments = (length / 2, 0.0, 0.0), (AXIAL_FRACTION * inertia, inertia, inertia)
            vis = Visual("cylinder", (0.015, length), (length / 2, 0.0, 0.0), (0.0, 1.5707963267948966, 0.0), (0.8, 0.5, 0.1, 1.0))
        links.append(Link(f"arm_link_{i + 1}", Inertial(mass, com, moments), vis))
        joints.append(
            Joint(
                ARM_JOINTS[i], "revolute", parents[i], f"arm_link_{i + 1}", origins[i], axes[i],
                limits=(a.lower_limits_rad[i], a.upper_limits_rad[i]),
                effort=arm_act.torque_limit_nm, velocity=arm_act.velocity_limit_rad_s,
                armature=arm_act.armature_kgm2 * errors.armature_scale[2 + i],
            )
        )
    return links, joints


def _tool(robot: RobotConfig, payload_kg: float) -> tuple[list, list]:
    """The tool frame at the tip of link 3; a payload is a point mass there. A tiny inertia
    keeps the fixed link well formed for parsers that reject zero inertia."""
    tool_inertial = Inertial(payload_kg, (0.0, 0.0, 0.0), (1e-9, 1e-9, 1e-9)) if payload_kg > 0 else None
    link = Link(TOOL_FRAME, tool_inertial, Visual("box", (0.02, 0.04, 0.02), color=(0.9, 0.1, 0.1, 1.0)))
    joint = Joint("tool_joint", "fixed", "arm_link_3", TOOL_FRAME, (robot.arm.lengths_m[2], 0.0, 0.0))
    return [link], [joint]
