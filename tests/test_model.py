"""The rigid-body model: reduced dynamics, kinematics, the non-holonomic map and the URDF.

Random states come from numpy generators with fixed seeds, so a failure reproduces.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.model.description import ARM_JOINTS, WHEEL_JOINTS, describe_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.model.kinematics import Kinematics
from mobets.core.model.multibody import MobileManipulator, integrate_platform
from mobets.core.model.urdf import to_urdf

SEEDS = range(8)
SAMPLES_PER_SEED = 4
GRAVITY = 9.81


def random_theta(rng: np.random.Generator) -> np.ndarray:
    # Wheels turn freely; the arm is drawn from a range a bit wider than its limits,
    # since the model itself must hold everywhere, not only where the limits allow.
    return np.concatenate([rng.uniform(-10.0, 10.0, 2), rng.uniform(-3.0, 3.0, 3)])


def random_theta_dot(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(-20.0, 20.0, 2), rng.uniform(-3.0, 3.0, 3)])


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0), rng.uniform(-math.pi, math.pi)])


def states(seed: int, n: int = SAMPLES_PER_SEED):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield random_theta(rng), random_theta_dot(rng)


@pytest.fixture(params=["nominal", "true"])
def any_robot(request, robot: MobileManipulator, true_model: MobileManipulator) -> MobileManipulator:
    return robot if request.param == "nominal" else true_model


def expected_total_mass(cfg: MobetsConfig, scenario: ScenarioConfig | None = None) -> float:
    """Platform + two wheels + three links (+ payload), from the configuration alone."""
    p, w, a = cfg.robot.platform, cfg.robot.wheel, cfg.robot.arm
    if scenario is None:
        return p.mass_kg + 2 * w.mass_kg + sum(a.masses_kg)
    e = scenario.parameter_errors
    return (
        p.mass_kg * e.platform_mass_scale
        + 2 * w.mass_kg
        + sum(m * s for m, s in zip(a.masses_kg, e.link_mass_scale))
        + scenario.payload.mass_kg
    )


def closed_form_ee(cfg: MobetsConfig, pose: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """FK by hand: joint 1 yaws, joints 2 and 3 pitch up for positive angles."""
    p, a = cfg.robot.platform, cfg.robot.arm
    l1, l2, l3 = a.lengths_m
    x, y, phi_v = pose
    t1, t2, t3 = theta[2:]
    reach = l2 * math.cos(t2) + l3 * math.cos(t2 + t3)
    psi = phi_v + t1
    return np.array([
        x + p.arm_mount_x_m * math.cos(phi_v) + reach * math.cos(psi),
        y + p.arm_mount_x_m * math.sin(phi_v) + reach * math.sin(psi),
        p.arm_mount_z_m + l1 + l2 * math.sin(t2) + l3 * math.sin(t2 + t3),
        phi_v + t1,
    ])


# --- Property 1: M_bar symmetric positive definite ------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_mass_matrix_symmetric_positive_definite(any_robot: MobileManipulator, seed: int) -> None:
    dyn = ReducedDynamics(any_robot)
    for theta, _ in states(seed):
        M = dyn.mass_matrix(theta)
        assert M.shape == (5, 5)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12 * np.abs(M).max())
        eig = np.linalg.eigvalsh(0.5 * (M + M.T))
        # The smallest eigenvalue is the wheel-plus-armature inertia, a few 1e-3 kg m^2:
        # asking for well above round-off catches a merely semi-definite matrix.
        assert eig.min() > 1e-4, f"M_bar not positive definite at theta = {theta}: {eig}"


def test_mass_matrix_straight_drive_energy(cfg: MobetsConfig, dynamics: ReducedDynamics) -> None:
    # Both wheels at 1 rad/s, arm still: the robot translates at v = r, and each wheel
    # spins at 1 rad/s with its rotor, so u^T M_bar u = m_total r^2 + 2 (I_spin + armature).
    r = cfg.robot.platform.wheel_radius_m
    u = np.array([1.0, 1.0, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(11)
    for _ in range(5):
        M = dynamics.mass_matrix(random_theta(rng))
        expected = expected_total_mass(cfg) * r**2 + 2 * (
            cfg.robot.wheel.spin_inertia_kgm2 + cfg.actuators.wheel.armature_kgm2
        )
        assert u @ M @ u == pytest.approx(expected, rel=1e-9)


# --- Property 2: M_bar_dot - 2 C_bar skew-symmetric ------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_mass_matrix_derivative_minus_twice_coriolis_is_skew(any_robot: MobileManipulator, seed: int) -> None:
    dyn = ReducedDynamics(any_robot)
    h = 1e-6
    for theta, theta_dot in states(seed):
        M_dot = (dyn.mass_matrix(theta + h * theta_dot) - dyn.mass_matrix(theta - h * theta_dot)) / (2 * h)
        C = dyn.coriolis_matrix(theta, theta_dot)
        N = M_dot - 2 * C
        # Not trivially zero: the Coriolis terms of these states are O(1e-2 .. 1e-1).
        assert np.abs(C).max() > 1e-4
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-8)


@pytest.mark.parametrize("seed", SEEDS)
def test_coriolis_times_rate_plus_gravity_is_bias(any_robot: MobileManipulator, seed: int) -> None:
    dyn = ReducedDynamics(any_robot)
    for theta, theta_dot in states(seed):
        lhs = dyn.coriolis_matrix(theta, theta_dot) @ theta_dot + dyn.gravity(theta)
        bias = dyn.bias(theta, theta_dot)
        np.testing.assert_allclose(lhs, bias, rtol=1e-10, atol=1e-12)
        M, h = dyn.terms(theta, theta_dot)
        np.testing.assert_allclose(M, dyn.mass_matrix(theta), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(h, bias, rtol=1e-12, atol=1e-15)


def test_gravity_by_hand(cfg: MobetsConfig, dynamics: ReducedDynamics) -> None:
    # Arm stretched out horizontally: the wheels and the yaw joint carry no gravity load,
    # and joints 2 and 3 hold the links' weight at their lever arms (centres mid-length).
    a = cfg.robot.arm
    _, l2, l3 = a.lengths_m
    _, m2, m3 = a.masses_kg
    G = dynamics.gravity(np.zeros(5))
    expected = [0.0, 0.0, 0.0, GRAVITY * (m2 * l2 / 2 + m3 * (l2 + l3 / 2)), GRAVITY * m3 * l3 / 2]
    np.testing.assert_allclose(G, expected, rtol=1e-9, atol=1e-12)


# --- the reduced terms depend on the arm angles only ------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_reduced_terms_do_not_depend_on_wheel_angles(any_robot: MobileManipulator, seed: int) -> None:
    dyn = ReducedDynamics(any_robot)
    rng = np.random.default_rng(100 + seed)
    for theta, theta_dot in states(seed):
        other = theta.copy()
        other[:2] = rng.uniform(-50.0, 50.0, 2)
        np.testing.assert_allclose(dyn.mass_matrix(other), dyn.mass_matrix(theta), rtol=0, atol=1e-14)
        np.testing.assert_allclose(dyn.coriolis_matrix(other, theta_dot), dyn.coriolis_matrix(theta, theta_dot), rtol=0, atol=1e-13)
        np.testing.assert_allclose(dyn.gravity(other), dyn.gravity(theta), rtol=0, atol=1e-13)
        np.testing.assert_allclose(dyn.bias(other, theta_dot), dyn.bias(theta, theta_dot), rtol=0, atol=1e-13)


def test_reduced_terms_do_depend_on_arm_angles(dynamics: ReducedDynamics) -> None:
    # The counterpart of the test above: otherwise a model that ignored theta would pass it.
    base = np.array([0.0, 0.0, 0.0, 0.3, -0.4])
    for j in (3, 4):
        moved = base.copy()
        moved[j] += 0.5
        assert np.abs(dynamics.mass_matrix(moved) - dynamics.mass_matrix(base)).max() > 1e-5
        assert np.abs(dynamics.gravity(moved) - dynamics.gravity(base)).max() > 1e-3


# --- forward kinematics ---------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_jacobian_matches_nonholonomic_finite_differences(robot: MobileManipulator, kinematics: Kinematics, seed: int) -> None:
    rng = np.random.default_rng(200 + seed)
    h = 1e-5
    for trial in range(SAMPLES_PER_SEED):
        pose, theta = random_pose(rng), random_theta(rng)
        u = rng.normal(size=5)
        if trial == 0:
            u[1] = u[0]  # a straight drive: integrate_platform's chord branch
        _, J = kinematics.ee_pose_and_jacobian(pose, theta)
        # The platform cannot be perturbed freely: it moves where the wheels roll it.
        ahead = integrate_platform(pose, (h * u[0], h * u[1]), robot)
        behind = integrate_platform(pose, (-h * u[0], -h * u[1]), robot)
        fd = (kinematics.ee_pose(ahead, theta + h * u) - kinematics.ee_pose(behind, theta - h * u)) / (2 * h)
        Ju = J @ u
        np.testing.assert_allclose(fd, Ju, rtol=1e-6, atol=1e-6 * np.abs(Ju).max())


@pytest.mark.parametrize("seed", SEEDS)
def test_ee_pose_matches_closed_form(cfg: MobetsConfig, kinematics: Kinematics, seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    for _ in range(SAMPLES_PER_SEED):
        pose, theta = random_pose(rng), random_theta(rng)
        P, _ = kinematics.ee_pose_and_jacobian(pose, theta)
        expected = closed_form_ee(cfg, pose, theta)
        np.testing.assert_allclose(P, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kinematics.ee_pose(pose, theta), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_phi_is_platform_heading_plus_joint_1(robot: MobileManipulator, kinematics: Kinematics, seed: int) -> None:
    rng = np.random.default_rng(400 + seed)
    for _ in range(SAMPLES_PER_SEED):
        pose = random_pose(rng)
        theta = random_theta(rng)
        theta[3:] = rng.uniform(-1.2, 1.2, 2) / 2  # keep the tool off the vertical
        P = kinematics.ee_pose(pose, theta)
        assert P[3] == pose[2] + theta[2]
        # And it is the tool's real heading (pinocchio's placement): its x axis projected on the floor.
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, robot.configuration(theta, tuple(pose)))
        R = data.oMf[robot.tool_frame].rotation
        heading = math.atan2(R[1, 0], R[0, 0])
        assert math.remainder(heading - P[3], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_fk_at_home_posture(cfg: MobetsConfig, kinematics: Kinematics) -> None:
    p, a = cfg.robot.platform, cfg.robot.arm
    P = kinematics.ee_pose(np.zeros(3), np.zeros(5))
    expected = [p.arm_mount_x_m + a.lengths_m[1] + a.lengths_m[2], 0.0, p.arm_mount_z_m + a.lengths_m[0], 0.0]
    np.testing.assert_allclose(P, expected, rtol=0, atol=1e-12)


def test_fk_yaw_quarter_turn(cfg: MobetsConfig, kinematics: Kinematics) -> None:
    p, a = cfg.robot.platform, cfg.robot.arm
    theta = np.array([0.0, 0.0, math.pi / 2, 0.0, 0.0])
    P = kinematics.ee_pose(np.array([1.0, 2.0, 0.0]), theta)
    # Joint 1 turns the arm to the left (+y).
    expected = [1.0 + p.arm_mount_x_m, 2.0 + a.lengths_m[1] + a.lengths_m[2], p.arm_mount_z_m + a.lengths_m[0], math.pi / 2]
    np.testing.assert_allclose(P, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("joint", [3, 4])
def test_positive_pitch_raises_tool(kinematics: Kinematics, joint: int) -> None:
    pose = np.zeros(3)
    home = kinematics.ee_pose(pose, np.zeros(5))
    theta = np.zeros(5)
    theta[joint] = 0.3
    lifted = kinematics.ee_pose(pose, theta)
    assert lifted[2] > home[2] + 0.01
    assert lifted[0] < home[0]  # the link rotates up and back, it does not stretch
    _, J = kinematics.ee_pose_and_jacobian(pose, np.zeros(5))
    assert J[2, joint] > 0.0


# --- the non-holonomic map -------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_T_maps_wheel_rates_to_rolling_base_velocity(robot: MobileManipulator, seed: int) -> None:
    r, l = robot.wheel_radius, robot.half_track
    rng = np.random.default_rng(500 + seed)
    for _ in range(SAMPLES_PER_SEED):
        thd = random_theta_dot(rng)
        v = robot.velocity(thd)
        np.testing.assert_allclose(v, robot.T @ thd, rtol=0, atol=0)
        assert v[0] == pytest.approx(r * (thd[0] + thd[1]) / 2, rel=1e-12)
        assert v[1] == 0.0  # no sideways motion, whatever the wheels do
        assert v[2] == pytest.approx(r * (thd[0] - thd[1]) / (2 * l), rel=1e-12)
        np.testing.assert_array_equal(v[robot.v_index], thd)


@pytest.mark.parametrize("seed", SEEDS[:4])
def test_T_keeps_wheel_contact_points_still(robot: MobileManipulator, seed: int) -> None:
    # Rolling without slipping, checked by pinocchio itself: the points of the wheels that
    # touch the floor have zero velocity. This pins the signs of T and of the wheel axes.
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(600 + seed)
    for _ in range(SAMPLES_PER_SEED):
        theta, thd, pose = random_theta(rng), random_theta_dot(rng), random_pose(rng)
        q = robot.configuration(theta, tuple(pose))
        pin.forwardKinematics(model, data, q, robot.velocity(thd))
        for name in WHEEL_JOINTS:
            jid = model.getJointId(name)
            vel = pin.getVelocity(model, data, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            contact = vel.linear + np.cross(vel.angular, [0.0, 0.0, -robot.wheel_radius])
            np.testing.assert_allclose(contact, 0.0, atol=1e-12)


def test_right_wheel_faster_turns_left(robot: MobileManipulator) -> None:
    r, l = robot.wheel_radius, robot.half_track
    d_r, d_l = 3.0, 1.0
    rates = robot.platform_rates(0.0, np.array([d_r, d_l, 0.0, 0.0, 0.0]))
    assert rates[2] > 0.0
    np.testing.assert_allclose(rates, [r * (d_r + d_l) / 2, 0.0, r * (d_r - d_l) / (2 * l)], rtol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_platform_rates_along_heading(robot: MobileManipulator, seed: int) -> None:
    r, l = robot.wheel_radius, robot.half_track
    rng = np.random.default_rng(700 + seed)
    for _ in range(SAMPLES_PER_SEED):
        phi = rng.uniform(-math.pi, math.pi)
        thd = random_theta_dot(rng)
        v = r * (thd[0] + thd[1]) / 2
        omega = r * (thd[0] - thd[1]) / (2 * l)
        rates = robot.platform_rates(phi, thd)
        np.testing.assert_allclose(rates, [v * math.cos(phi), v * math.sin(phi), omega], rtol=1e-12, atol=1e-14)
        assert -rates[0] * math.sin(phi) + rates[1] * math.cos(phi) == pytest.approx(0.0, abs=1e-12)
        # The same motion as pinocchio's planar joint given v = T theta_dot (its velocity
        # is in the platform's frame, so the rates are that velocity rotated by phi).
        q = robot.configuration(np.zeros(5), (0.3, -0.2, phi))
        dt = 1e-7
        q1 = pin.integrate(robot.model, q, robot.velocity(thd) * dt)
        fd = np.array([(q1[0] - q[0]) / dt, (q1[1] - q[1]) / dt,
                       math.remainder(math.atan2(q1[3], q1[2]) - phi, 2 * math.pi) / dt])
        np.testing.assert_allclose(fd, rates, rtol=1e-5, atol=1e-6)


def test_integrate_platform_composes_arcs(robot: MobileManipulator) -> None:
    # An exact arc integrator: two halves of a constant-ratio turn make the whole turn.
    pose = np.array([0.5, -1.0, 0.4])
    for d_r, d_l in ((4.0, 1.0), (-2.0, 3.0), (2.5, 2.5)):
        whole = integrate_platform(pose, (d_r, d_l), robot)
        halves = integrate_platform(integrate_platform(pose, (d_r / 2, d_l / 2), robot), (d_r / 2, d_l / 2), robot)
        np.testing.assert_allclose(whole, halves, rtol=0, atol=1e-12)
        assert whole[2] == pytest.approx(pose[2] + robot.wheel_radius * (d_r - d_l) / (2 * robot.half_track), rel=1e-12)


# --- the URDF and the model built from it -------------------------------------------------


def test_urdf_joints(cfg: MobetsConfig) -> None:
    root = ET.fromstring(to_urdf(describe_robot(cfg.robot, cfg.actuators)))
    assert root.tag == "robot"
    joints = {j.get("name"): j for j in root.findall("joint")}
    assert set(joints) == {*WHEEL_JOINTS, *ARM_JOINTS, "tool_joint"}
    links = {link.get("name") for link in root.findall("link")}
    for j in joints.values():
        assert j.find("parent").get("link") in links
        assert j.find("child").get("link") in links

    wheel = cfg.actuators.wheel
    for name in WHEEL_JOINTS:
        j = joints[name]
        assert j.get("type") == "continuous"
        assert j.find("parent").get("link") == "base_link"
        limit = j.find("limit")
        assert limit.get("lower") is None and limit.get("upper") is None
        assert float(limit.get("effort")) == pytest.approx(wheel.torque_limit_nm)
        assert float(limit.get("velocity")) == pytest.approx(wheel.velocity_limit_rad_s)
    # The right wheel is on the right (-y), both at axle height r.
    r, l = cfg.robot.platform.wheel_radius_m, cfg.robot.platform.half_track_m
    for name, y in (("right_wheel_joint", -l), ("left_wheel_joint", l)):
        xyz = [float(x) for x in joints[name].find("origin").get("xyz").split()]
        np.testing.assert_allclose(xyz, [0.0, y, r], atol=1e-12)

    arm = cfg.robot.arm
    for i, name in enumerate(ARM_JOINTS):
        j = joints[name]
        assert j.get("type") == "revolute"
        limit = j.find("limit")
        assert float(limit.get("lower")) == pytest.approx(arm.lower_limits_rad[i], abs=1e-9)
        assert float(limit.get("upper")) == pytest.approx(arm.upper_limits_rad[i], abs=1e-9)
        assert float(limit.get("effort")) == pytest.approx(cfg.actuators.arm.torque_limit_nm)
    assert [joints[n].find("parent").get("link") for n in ARM_JOINTS] == ["base_link", "arm_link_1", "arm_link_2"]

    tool = joints["tool_joint"]
    assert tool.get("type") == "fixed"
    assert tool.find("parent").get("link") == "arm_link_3"
    assert tool.find("limit") is None and tool.find("axis") is None


def test_pinocchio_model_limits_match_config(cfg: MobetsConfig, robot: MobileManipulator) -> None:
    arm = cfg.robot.arm
    np.testing.assert_allclose(robot.lower[2:], arm.lower_limits_rad)
    np.testing.assert_allclose(robot.upper[2:], arm.upper_limits_rad)
    model = pin.buildModelFromXML(to_urdf(describe_robot(cfg.robot, cfg.actuators)))
    for i, name in enumerate(ARM_JOINTS):
        idx = model.joints[model.getJointId(name)].idx_q
        assert model.lowerPositionLimit[idx] == pytest.approx(arm.lower_limits_rad[i], abs=1e-9)
        assert model.upperPositionLimit[idx] == pytest.approx(arm.upper_limits_rad[i], abs=1e-9)


def urdf_masses(urdf: str) -> tuple[float, float]:
    """Total mass of the URDF's bodies as pinocchio parses it, on a fixed and a planar root.

    On a fixed base, base_link is welded to the world: pinocchio puts its inertia in the
    universe body, which computeTotalMass leaves out, so the fixed model is summed by hand.
    """
    fixed = pin.buildModelFromXML(urdf)
    planar = pin.buildModelFromXML(urdf, pin.JointModelPlanar())
    return sum(i.mass for i in fixed.inertias), pin.computeTotalMass(planar)


def test_urdf_total_mass_nominal(cfg: MobetsConfig, robot: MobileManipulator) -> None:
    fixed, planar = urdf_masses(to_urdf(describe_robot(cfg.robot, cfg.actuators)))
    assert fixed == pytest.approx(expected_total_mass(cfg), rel=1e-9)
    assert planar == pytest.approx(expected_total_mass(cfg), rel=1e-9)
    # The model the controllers use carries the same bodies.
    assert pin.computeTotalMass(robot.model) == pytest.approx(expected_total_mass(cfg), rel=1e-9)


def test_urdf_total_mass_true(cfg: MobetsConfig, scenario: ScenarioConfig, true_model: MobileManipulator) -> None:
    desc = describe_robot(cfg.robot, cfg.actuators, scenario.parameter_errors, scenario.payload.mass_kg)
    fixed, planar = urdf_masses(to_urdf(desc))
    assert fixed == pytest.approx(expected_total_mass(cfg, scenario), rel=1e-9)
    assert planar == pytest.approx(expected_total_mass(cfg, scenario), rel=1e-9)
    assert pin.computeTotalMass(true_model.model) == pytest.approx(expected_total_mass(cfg, scenario), rel=1e-9)


def test_true_robot_differs_from_nominal_by_scenario(
    cfg: MobetsConfig, scenario: ScenarioConfig, robot: MobileManipulator, true_model: MobileManipulator
) -> None:
    e = scenario.parameter_errors
    p, a = cfg.robot.platform, cfg.robot.arm
    extra = (
        p.mass_kg * (e.platform_mass_scale - 1)
        + sum(m * (s - 1) for m, s in zip(a.masses_kg, e.link_mass_scale))
        + scenario.payload.mass_kg
    )
    assert extra > 0.1  # the shipped scenario has errors; the comparison below means something
    difference = pin.computeTotalMass(true_model.model) - pin.computeTotalMass(robot.model)
    assert difference == pytest.approx(extra, rel=1e-9)
    # The armatures carry their scales too (joint order theta = [R, L, 1, 2, 3]).
    act = cfg.actuators
    nominal_arm = [act.wheel.armature_kgm2] * 2 + [act.arm.armature_kgm2] * 3
    np.testing.assert_allclose(robot.model.armature[robot.v_index], nominal_arm, rtol=1e-12)
    np.testing.assert_allclose(
        true_model.model.armature[true_model.v_index], np.multiply(nominal_arm, e.armature_scale), rtol=1e-12
    )
