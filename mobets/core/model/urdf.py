"""URDF text of a robot description: what viewers load, and what pinocchio parses."""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from mobets.core.model.description import Joint, Link, RobotDescription


def _v(xs) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def _link(link: Link) -> list[str]:
    out = [f"  <link name={quoteattr(link.name)}>"]
    if link.inertial is not None:
        i = link.inertial
        out += [
            "    <inertial>",
            f'      <origin xyz="{_v(i.com)}" rpy="0 0 0"/>',
            f'      <mass value="{i.mass:.9g}"/>',
            f'      <inertia ixx="{i.inertia[0]:.9g}" iyy="{i.inertia[1]:.9g}" izz="{i.inertia[2]:.9g}" ixy="0" ixz="0" iyz="0"/>',
            "    </inertial>",
        ]
    if link.visual is not None:
        v = link.visual
        geom = f'<box size="{_v(v.size)}"/>' if v.shape == "box" else f'<cylinder radius="{v.size[0]:.9g}" length="{v.size[1]:.9g}"/>'
        out += [
            "    <visual>",
            f'      <origin xyz="{_v(v.origin_xyz)}" rpy="{_v(v.origin_rpy)}"/>',
            f"      <geometry>{geom}</geometry>",
            f'      <material name="{link.name}_colour"><color rgba="{_v(v.color)}"/></material>',
            "    </visual>",
        ]
    out.append("  </link>")
    return out


def _joint(j: Joint) -> list[str]:
    out = [
        f"  <joint name={quoteattr(j.name)} type={quoteattr(j.kind)}>",
        f"    <parent link={quoteattr(j.parent)}/>",
        f"    <child link={quoteattr(j.child)}/>",
        f'    <origin xyz="{_v(j.origin_xyz)}" rpy="0 0 0"/>',
    ]
    if j.kind != "fixed":
        out.append(f'    <axis xyz="{_v(j.axis)}"/>')
        lo, hi = j.limits if j.limits is not None else (0.0, 0.0)
        bounds = f' lower="{lo:.9g}" upper="{hi:.9g}"' if j.limits is not None else ""
        out.append(f'    <limit effort="{j.effort:.9g}" velocity="{j.velocity:.9g}"{bounds}/>')
    out.append("  </joint>")
    return out


def to_urdf(desc: RobotDescription) -> str:
    """URDF for the arm and wheels on a fixed base; the planar root joint is added by the
    model builder (URDF cannot express it), and a viewer places the base from the pose."""
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(desc.name)}>"]
    for link in desc.links:
        lines += _link(link)
    for joint in desc.joints:
        lines += _joint(joint)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
