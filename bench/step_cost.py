"""Step cost of each controller and of the model terms, in microseconds per call.

    python bench/step_cost.py [--calls N]

Prints p50 and p99 over N calls on random states. These are shared 2-core VMs that
stall, so read p99 as an upper bound; p50 is the figure to compare.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np
import pinocchio as pin
from mobets.core.plant import Plant

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.core.control.eso import EsoParams, eso_step
from mobets.core.control.law import make_controller
from mobets.core.model import nominal_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.model.kinematics import Kinematics
from mobets.loop.pose_feedback import PoseFeedback


def measure(fn, calls: int) -> tuple[float, float]:
    for _ in range(min(1000, calls)):  # warm caches and numpy's dispatch
        fn()
    samples = np.empty(calls)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for i in range(calls):
            t0 = clock()
            fn()
            samples[i] = clock() - t0
    finally:
        gc.enable()
    return float(np.percentile(samples, 50) / 1e3), float(np.percentile(samples, 99) / 1e3)


def pinocchio_pose_and_jacobian(robot, data, q, pose, theta):
    """P_e and J through pinocchio's own frame algorithms, as Kinematics did before."""
    robot.configuration(theta, (pose[0], pose[1], pose[2]), out=q)
    J6 = pin.computeFrameJacobian(robot.model, data, q, robot.tool_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    pin.updateFramePlacement(robot.model, data, robot.tool_frame)
    p = data.oMf[robot.tool_frame].translation
    return np.array([p[0], p[1], p[2], pose[2] + theta[2]]), np.vstack([J6[:3] @ robot.T, J6[5] @ robot.T])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    cfg = load_config()
    robot = nominal_robot(cfg)
    dyn, kin = ReducedDynamics(robot), Kinematics(robot)
    rng = np.random.default_rng(0)
    theta, theta_dot = rng.normal(size=5) * 0.5, rng.normal(size=5) * 0.5
    ref = (theta + 0.01, theta_dot - 0.02, rng.normal(size=5))
    pose = np.array([1.0, 0.1, 0.2])
    eso = EsoParams.from_bandwidth(cfg.eso.w0, cfg.eso.alpha1, cfg.eso.alpha2, cfg.eso.delta)
    z = np.zeros((3, 5))
    data, q = robot.model.createData(), np.zeros(robot.model.nq)
    feedback = PoseFeedback(robot, update_s=0.0)  # updates on every call
    P_d = kin.ee_pose(pose, theta) + 0.001
    rows = [
        ("M_bar (crba, projected)", lambda: dyn.mass_matrix(theta)),
        ("C_bar theta_dot + G_bar (nle)", lambda: dyn.bias(theta, theta_dot)),
        ("M_bar and bias together", lambda: dyn.terms(theta, theta_dot)),
        ("C_bar (Coriolis matrix)", lambda: dyn.coriolis_matrix(theta, theta_dot)),
        ("G_bar", lambda: dyn.gravity(theta)),
        ("forward dynamics (theta_dd)", lambda: dyn.forward(theta, theta_dot, theta)),
        ("FK P_e alone (compiled)", lambda: kin.ee_pose(pose, theta)),
        ("FK P_e + Jacobian (4x5, compiled)", lambda: kin.ee_pose_and_jacobian(pose, theta)),
        ("FK P_e + Jacobian (4x5, pinocchio's bindings: what the compiled one replaced)",
         lambda: pinocchio_pose_and_jacobian(robot, data, q, pose, theta)),
        ("pose feedback, its 100 Hz update", lambda: feedback.step(pose, theta, P_d, *ref[:2], 0.002)),
        ("ESO step alone", lambda: eso_step(z, theta, theta_dot, 0.002, eso)),
    ]
    # The compiled step (what the loop runs) beside the numpy reference it replaced, in
    # the same run: on these VMs only same-run figures compare.
    for name in ("nftsm", "eso-nftsm"):
        for disc in ("implicit", "explicit"):
            c = cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"discretization": disc})})
            for compiled, label in ((False, "numpy reference"), (True, "compiled")):
                ctl = make_controller(name, c, ReducedDynamics(robot), compiled=compiled)
                ctl.reset(theta, theta_dot)
                rows.append((f"controller step: {name} ({disc}, {label})",
                             lambda ctl=ctl: ctl.step(theta, theta_dot, *ref, 0.002)))
    scenario = load_scenario(scenario_path(cfg))
    plant = Plant.from_config(cfg, scenario)
    plant.reset(theta, np.zeros(5), pose)
    tau = np.zeros(5)
    rows.append(("plant: one 2 ms period (4 RK4 substeps)", lambda: plant.advance(0.002, tau)))

    print(f"| call | p50 µs | p99 µs |  ({args.calls} calls each)")
    print("|---|---|---|")
    for name, fn in rows:
        p50, p99 = measure(fn, args.calls if "plant" not in name else max(1000, args.calls // 10))
        print(f"| {name} | {p50:.1f} | {p99:.1f} |")


if __name__ == "__main__":
    main()
