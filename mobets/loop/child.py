"""The control loop's own process, the child's side: build everything, configure, run,
report back (mobets.loop.process starts it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobets.core.control.law import make_controller
from mobets.core.model import nominal_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.reference import end_of_run
from mobets.loop.control_loop import ControlLoop, FaultBudget
from mobets.loop.failure import LoopFailure
from mobets.loop.pose_feedback import pose_feedback
from mobets.loop.realtime import enter_realtime, leave_realtime
from mobets.loop.rows import WIDTH
from mobets.loop.schedule import WALL_CLOCK, LoopClock
from mobets.loop.spec import LoopSpec
from mobets.reference_cache import cached_reference
from mobets.signals import install_interrupt_once, terminate_with_parent
from mobets.telemetry.ring import TelemetryRing


@dataclass(frozen=True)
class LoopParts:
    """What a loop is made of besides its hardware: pure, built before the hardware is
    touched, so that nothing slow stands between configuring the devices and driving them."""

    robot: object  # the nominal MobileManipulator
    reference: object  # ReferenceSamples at the control times
    controller: object


def loop_parts(spec: LoopSpec) -> LoopParts:
    robot = nominal_robot(spec.cfg)
    n = int(np.floor(spec.duration_s * spec.rate_hz + 1e-9)) + 1
    reference = cached_reference(spec.cfg, robot, horizon_s=spec.duration_s).sample(np.arange(n) / spec.rate_hz)
    return LoopParts(robot, reference, make_controller(spec.controller, spec.cfg, ReducedDynamics(robot)))


def make_loop(spec: LoopSpec, parts: LoopParts, hardware, ring: TelemetryRing, stop_request,
              clock: LoopClock = WALL_CLOCK) -> ControlLoop:
    """The spec's control loop on `hardware` (configured), publishing into `ring`, on `clock`
    (the wall's; a test's virtual one)."""
    lc = spec.cfg.loop
    return ControlLoop(hardware, parts.controller, parts.reference, parts.robot, ring, spec.rate_hz,
                       lockstep=spec.lockstep, budget=FaultBudget(lc.max_consecutive_failures, lc.max_stale_ms / 1000.0),
                       spin_s=lc.spin_us * 1e-6, start_tolerance=lc.start_tolerance_rad,
                       approach_rate=lc.approach_rate_rad_s, stop_request=stop_request,
                       pose_feedback=pose_feedback(spec.cfg, parts.robot),
                       write_delay_s=spec.delays_s[1] if spec.lockstep and any(spec.delays_s) else None,
                       compensate_latency=lc.compensate_latency, hold_aware=lc.hold_aware,
                       end_reason=end_of_run(spec.duration_s, spec.cfg.trajectory.duration_s), clock=clock)


def summary_of(result, hardware) -> dict:
    """The loop's result as the parent takes it (plain values, through the pipe)."""
    return {"exit": result.exit, "exit_reason": result.exit_reason, "ticks": result.ticks, "missed": result.missed,
            **result.stats.summary(), "cpu_s": result.cpu_s, "wall_s": result.wall_s,
            "deactivate_errors": result.deactivate_errors, "bus": hardware.counters(), "robot": hardware.found()}


def run_child(spec: LoopSpec, conn, links_in, stop_request, parent_pid: int) -> None:
    install_interrupt_once()  # SIGTERM ends a run as Ctrl-C does
    terminate_with_parent(parent_pid)  # and so does the parent's death
    from mobets.hardware import RobotHardware  # the drivers are the child's alone: not imported by the parent

    ring = TelemetryRing.attach(spec.ring_name, spec.ring_capacity, WIDTH)
    hardware = None
    try:
        parts = loop_parts(spec)
        try:
            links = links_in.recv()
        except EOFError:  # the parent closed it unsent: it is ending the run before it began
            links = None
        if links is None:
            return
        hardware = RobotHardware(spec.cfg, links.dynamixel_url, links.can_interface, links.can_channel,
                                 rate_hz=spec.rate_hz, lockstep=spec.lockstep, delays_s=spec.delays_s)
        for note in hardware.configure():
            conn.send(("note", note))
        conn.send(("note", hardware.found_line()))
        loop = make_loop(spec, parts, hardware, ring, stop_request)
        for note in enter_realtime(spec.cpu) if not spec.lockstep else []:
            conn.send(("note", note))
        conn.send(("running", None))
        try:
            result = loop.run()
        finally:
            leave_realtime()
        conn.send(("result", summary_of(result, hardware)))
    except KeyboardInterrupt:
        conn.send(("result", {"exit": "interrupted", "exit_reason": "interrupted before the loop started",
                              "ticks": 0, "missed": 0}))
    except Exception as e:  # noqa: BLE001 - reported to the parent, classified by its type
        conn.send(("error", LoopFailure.of(e)))
    finally:
        if hardware is not None:
            hardware.close()
        ring.close()
        conn.close()
