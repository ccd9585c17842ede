"""The reference: theta_d(t) by closed-loop IK, its timing, and its checks at load time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mobets.core.config import ConfigError, MobetsConfig, load_config
from mobets.core.model import nominal_robot
from mobets.core.model.kinematics import Kinematics
from mobets.core.model.multibody import MobileManipulator
from mobets.core.reference import Reference, ReferenceSamples, build_reference, end_of_run, quintic

# A short path that turns and climbs down: unlike the shipped one (straight along x at
# phi = 0), it makes the platform's heading and lateral motion non-trivial. 1.1 m in 2 s
# keeps the wheels under 20 rad/s, half their velocity limit.
TURNING = ("trajectory.end=[2.5, 0.4, 0.42, 0.6]", "trajectory.duration_s=2.0")
REST_TOL = 1e-6  # rad/s and rad/s^2: the IK's own error terms are around 1e-10


@pytest.fixture(scope="module")
def turning_cfg() -> MobetsConfig:
    return load_config(overrides=TURNING)


@pytest.fixture(scope="module")
def turning_robot(turning_cfg: MobetsConfig) -> MobileManipulator:
    return nominal_robot(turning_cfg)


@pytest.fixture(scope="module")
def turning_reference(turning_cfg: MobetsConfig, turning_robot: MobileManipulator) -> Reference:
    return build_reference(turning_cfg, turning_robot)


@pytest.fixture(params=["shipped", "turning"])
def case(request, cfg, robot, reference, turning_cfg, turning_robot, turning_reference):
    if request.param == "shipped":
        return cfg, robot, reference
    return turning_cfg, turning_robot, turning_reference


def off_node_times(duration: float) -> np.ndarray:
    """Times every millisecond, shifted off the 2 ms node grid."""
    return np.arange(0.0, duration, 0.001) + 0.0003


def ee_poses(kin: Kinematics, s: ReferenceSamples) -> np.ndarray:
    return np.array([kin.ee_pose(p, th) for p, th in zip(s.pose, s.theta)])


def cumulative_trapezoid(y: np.ndarray, h: float) -> np.ndarray:
    steps = h / 2 * (y[1:] + y[:-1])
    return np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(steps, axis=0)])


# --- the reference lies on the path ------------------------------------------------------


def test_initial_theta_puts_tool_on_start(cfg: MobetsConfig, robot: MobileManipulator, reference: Reference) -> None:
    kin = Kinematics(robot)
    start = np.array(cfg.trajectory.start)
    s = reference.sample(np.array([0.0]))
    np.testing.assert_allclose(kin.ee_pose(s.pose[0], s.theta[0]), start, rtol=0, atol=1e-9)
    np.testing.assert_allclose(kin.ee_pose(reference.initial_pose, reference.initial_theta), start, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.P[0], start, rtol=0, atol=0)


def test_reference_follows_path(case) -> None:
    cfg, robot, ref = case
    kin = Kinematics(robot)
    duration = cfg.trajectory.duration_s
    times = np.concatenate([off_node_times(duration), np.linspace(0.0, duration, 101)])
    s = ref.sample(times)
    P = ee_poses(kin, s)
    position_error = np.linalg.norm(P[:, :3] - s.P[:, :3], axis=1)
    assert position_error.max() < 1e-6, f"worst {position_error.max():.3g} m at t = {times[position_error.argmax()]:.4f} s"
    np.testing.assert_allclose(P[:, 3], s.P[:, 3], rtol=0, atol=1e-6)
    # And the path is the configured segment.
    np.testing.assert_allclose(s.P[-1], cfg.trajectory.end, rtol=0, atol=1e-12)


# --- rates and accelerations agree with the values -----------------------------------------


# Plain trapezoid, whose error is (duration) h^2/12 max|f''|: at 0.5 ms that is already
# 5e-6 rad/s for the turning path's accelerations, so the grid is 0.1 ms.
INTEGRATION_STEP_S = 1e-4


def test_theta_dot_integrates_to_theta(case) -> None:
    cfg, _, ref = case
    h = INTEGRATION_STEP_S
    s = ref.sample(np.arange(0.0, cfg.trajectory.duration_s + h / 2, h))
    np.testing.assert_allclose(s.theta[0] + cumulative_trapezoid(s.theta_dot, h), s.theta, rtol=0, atol=1e-6)


def test_theta_ddot_integrates_to_theta_dot(case) -> None:
    cfg, _, ref = case
    h = INTEGRATION_STEP_S
    s = ref.sample(np.arange(0.0, cfg.trajectory.duration_s + h / 2, h))
    np.testing.assert_allclose(s.theta_dot[0] + cumulative_trapezoid(s.theta_ddot, h), s.theta_dot, rtol=0, atol=1e-6)


# --- the platform moves as its wheels let it --------------------------------------------------


def test_platform_pose_is_nonholonomic(case) -> None:
    cfg, robot, ref = case
    duration = cfg.trajectory.duration_s
    t = off_node_times(duration)[10:-10]
    e = 1e-6
    ahead, behind, now = ref.sample(t + e), ref.sample(t - e), ref.sample(t)
    pose_dot = (ahead.pose - behind.pose) / (2 * e)
    pose_dot[:, 2] = (np.remainder(ahead.pose[:, 2] - behind.pose[:, 2] + math.pi, 2 * math.pi) - math.pi) / (2 * e)
    phi = now.pose[:, 2]
    lateral = -pose_dot[:, 0] * np.sin(phi) + pose_dot[:, 1] * np.cos(phi)
    assert np.abs(lateral).max() < 1e-7
    rates = np.array([robot.platform_rates(p, td) for p, td in zip(phi, now.theta_dot)])
    np.testing.assert_allclose(pose_dot, rates, rtol=0, atol=1e-7)


def test_turning_path_really_turns(turning_reference: Reference) -> None:
    # What makes the non-holonomy test above meaningful on this path.
    s = turning_reference.sample(np.linspace(0.0, 2.0, 41))
    assert np.ptp(s.pose[:, 2]) > 0.1
    assert np.ptp(s.pose[:, 1]) > 0.05


# --- smoothness -------------------------------------------------------------------------------


def test_quintic_timing_law() -> None:
    s, ds, dds = quintic(np.array([0.0, 1.0]))
    np.testing.assert_allclose(s, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(ds, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(dds, [0.0, 0.0], atol=1e-15)
    x = np.linspace(0.01, 0.99, 99)
    e = 1e-6
    s, ds, dds = quintic(x)
    np.testing.assert_allclose(ds, (quintic(x + e)[0] - quintic(x - e)[0]) / (2 * e), atol=1e-8)
    np.testing.assert_allclose(dds, (quintic(x + e)[1] - quintic(x - e)[1]) / (2 * e), atol=1e-8)
    assert np.all(np.diff(s) > 0) and np.all(ds > 0)
    assert quintic(0.5)[0] == pytest.approx(0.5)
    # Outside [0, 1] the law holds its end values.
    assert quintic(-0.5)[0] == 0.0 and quintic(1.5)[0] == 1.0


def test_path_starts_and_ends_at_rest(cfg: MobetsConfig, reference: Reference) -> None:
    _, Pd, Pdd = reference.path.at(np.array([0.0, cfg.trajectory.duration_s]))
    np.testing.assert_array_equal(Pd, 0.0)
    np.testing.assert_array_equal(Pdd, 0.0)


def test_reference_starts_at_rest(reference: Reference) -> None:
    s = reference.sample(np.array([0.0]))
    assert np.abs(s.theta_dot).max() < REST_TOL, f"theta_d_dot(0) = {s.theta_dot[0]}"
    assert np.abs(s.theta_ddot).max() < REST_TOL, f"theta_d_ddot(0) = {s.theta_ddot[0]}"


def test_reference_ends_at_rest(cfg: MobetsConfig, reference: Reference) -> None:
    s = reference.sample(np.array([cfg.trajectory.duration_s]))
    assert np.abs(s.theta_dot).max() < REST_TOL, f"theta_d_dot(end) = {s.theta_dot[0]}"
    assert np.abs(s.theta_ddot).max() < REST_TOL, f"theta_d_ddot(end) = {s.theta_ddot[0]}"


def test_reference_continuous_across_nodes(reference: Reference) -> None:
    nodes = reference.t[1:-1:7]
    e = 1e-9
    before, after = reference.sample(nodes - e), reference.sample(nodes + e)
    # Over 2e-9 s a C2 signal moves by rate * 2e-9: a few 1e-8 for 15 rad/s wheels.
    np.testing.assert_allclose(after.theta, before.theta, rtol=0, atol=1e-7)
    np.testing.assert_allclose(after.theta_dot, before.theta_dot, rtol=0, atol=1e-7)
    np.testing.assert_allclose(after.theta_ddot, before.theta_ddot, rtol=0, atol=1e-6)
    np.testing.assert_allclose(after.pose, before.pose, rtol=0, atol=1e-7)


def test_arm_within_joint_limits(case) -> None:
    cfg, _, ref = case
    arm = cfg.robot.arm
    s = ref.sample(np.linspace(0.0, cfg.trajectory.duration_s + 1.0, 4001))
    assert np.all(s.theta[:, 2:] >= np.array(arm.lower_limits_rad))
    assert np.all(s.theta[:, 2:] <= np.array(arm.upper_limits_rad))


# --- after the path --------------------------------------------------------------------------


def test_reference_holds_still_after_path(cfg: MobetsConfig, reference: Reference) -> None:
    duration = cfg.trajectory.duration_s
    end = reference.sample(np.array([duration]))
    later = reference.sample(duration + np.array([1e-4, 1e-3, 2e-3, 3e-3, 1e-2, 0.1, 1.0, 10.0]))
    np.testing.assert_allclose(later.theta_dot, 0.0, rtol=0, atol=REST_TOL)
    np.testing.assert_allclose(later.theta_ddot, 0.0, rtol=0, atol=REST_TOL)
    np.testing.assert_allclose(later.theta, np.broadcast_to(end.theta, later.theta.shape), rtol=0, atol=1e-9)
    np.testing.assert_allclose(later.pose, np.broadcast_to(end.pose, later.pose.shape), rtol=0, atol=1e-9)
    np.testing.assert_allclose(later.P, np.broadcast_to(cfg.trajectory.end, later.P.shape), rtol=0, atol=1e-12)


def test_reference_hold_is_constant(cfg: MobetsConfig, reference: Reference) -> None:
    # Well past the last node the sample does not drift or extrapolate.
    s = reference.sample(cfg.trajectory.duration_s + np.array([0.5, 1.0, 100.0]))
    np.testing.assert_array_equal(s.theta_dot, 0.0)
    np.testing.assert_array_equal(s.theta_ddot, 0.0)
    np.testing.assert_array_equal(s.theta, np.broadcast_to(s.theta[0], s.theta.shape))
    np.testing.assert_array_equal(s.pose, np.broadcast_to(s.pose[0], s.pose.shape))


# --- unreachable paths are configuration errors ---------------------------------------------


def test_out_of_reach_height_rejected_at_load() -> None:
    with pytest.raises(ConfigError, match=r"trajectory\.start"):
        load_config(overrides=("trajectory.start=[1.5, 0.0, 1.5, 0.0]",))
    with pytest.raises(ConfigError, match=r"trajectory\.end"):
        load_config(overrides=("trajectory.end=[5.5, 0.0, -0.2, 0.0]",))


def test_start_unreachable_at_nominal_posture_rejected() -> None:
    # Z = 0.62 m is within the arm's full reach (the load-time check passes), but not with
    # joint 3 held at its nominal -0.9 rad, which caps Z near 0.60 m.
    cfg = load_config(overrides=("trajectory.start=[1.5, 0.0, 0.62, 0.0]",))
    with pytest.raises(ConfigError, match=r"trajectory\.start"):
        build_reference(cfg, nominal_robot(cfg))


def test_path_beyond_joint_limits_rejected(turning_cfg: MobetsConfig, turning_reference: Reference) -> None:
    # The turning path takes joint 2 from 0.85 rad down to about 0.64 rad. A lower limit of
    # 0.75 still admits the nominal posture (0.8) and the start, but not the path.
    s = turning_reference.sample(np.linspace(0.0, turning_cfg.trajectory.duration_s, 201))
    assert s.theta[:, 3].min() < 0.75 < s.theta[0, 3]
    cfg = load_config(overrides=TURNING + ("robot.arm.lower_limits_rad=[-2.6, 0.75, -2.6]",))
    with pytest.raises(ConfigError, match=r"^trajectory: joint 2 leaves its limits"):
        build_reference(cfg, nominal_robot(cfg))


@pytest.mark.parametrize(("duration", "says"), [
    (4.0, "end of the trajectory"),
    (1.5, "end of the run's 1.5 s (--duration), before the trajectory's end at 4 s"),
    (6.0, "end of the run's 6 s, the trajectory's end held since 4 s"),
])
def test_a_run_that_ran_its_course_says_where_it_ended(duration, says):
    assert end_of_run(duration, 4.0) == says


def clik_law(robot: MobileManipulator, cfg: MobetsConfig, t: float, x: np.ndarray) -> np.ndarray:
    """The field as the module's docstring writes it, with numpy: theta_dot =
    J# (P_d_dot + K e) + (I - J# J) z, J# = W^-1 J^T (J W^-1 J^T)^-1, and the platform's
    rates from its wheels."""
    from mobets.core.reference import ARM_WEIGHT, IK_GAIN, POSTURE_GAIN, QUINTIC_PEAK_RATE, path_from_config

    path = path_from_config(cfg)
    P, J = Kinematics(robot).ee_pose_and_jacobian(x[:3], x[3:])
    Pd, Pd_dot, _ = path.at(t)
    e = Pd - P
    e[3] = math.remainder(e[3], 2 * math.pi)
    W_inv = np.diag([1.0, 1.0] + [1 / ARM_WEIGHT] * 3)
    J_sharp = W_inv @ J.T @ np.linalg.inv(J @ W_inv @ J.T)
    _, ds, _ = quintic(t / path.duration)
    z = np.zeros(5)
    z[2:] = -(POSTURE_GAIN * ds / QUINTIC_PEAK_RATE) * (x[5:] - np.array(cfg.robot.arm.nominal_posture_rad))
    theta_dot = J_sharp @ (Pd_dot + IK_GAIN * e) + (np.eye(5) - J_sharp @ J) @ z
    return np.concatenate([robot.platform_rates(x[2], theta_dot), theta_dot])


@pytest.mark.parametrize("t", [-0.1, 0.0, 0.7, 3.3, 5.0, 9.9, 10.0, 12.0])
def test_the_compiled_field_is_the_clik_law(cfg: MobetsConfig, robot: MobileManipulator, reference: Reference, t) -> None:
    """_Clik (compiled) against the law written out with numpy, off the reference's own
    states too (a pose error, an arm away from its posture), on and off the path's time."""
    from mobets.core.reference import _Clik, path_from_config

    field = _Clik(robot, path_from_config(cfg), np.array(cfg.robot.arm.nominal_posture_rad))
    rng = np.random.default_rng(int(100 * t) + 17)
    x = reference.x[min(len(reference.x) - 1, max(0, int(t / reference.step)))].copy()
    for offset in (np.zeros(8), rng.normal(0, 0.02, 8)):
        np.testing.assert_allclose(field(t, x + offset), clik_law(robot, cfg, t, x + offset), rtol=1e-9, atol=1e-10)


def test_the_compiled_timing_is_quintics() -> None:
    from mobets.core.reference import _timing_at

    for s in np.linspace(-0.5, 1.5, 81):
        q, dq, _ = quintic(s)
        assert _timing_at(s) == pytest.approx((float(q), float(dq)), rel=1e-12, abs=1e-12)  # powers round apart
