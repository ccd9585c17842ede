"""The control loop's own process: build everything, configure, run, report back.

The parent keeps the terminal, the telemetry and the files; the child keeps the robot.
They share a telemetry ring (shared memory) and a pipe, over which the child sends
one-line notes while it sets up and the LoopResult summary at the end.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.control.law import make_controller
from mobets.loop.control_loop import ControlLoop, FaultBudget
from mobets.loop.failure import LoopFailure
from mobets.loop.pose_feedback import pose_feedback
from mobets.loop.realtime import enter_realtime, leave_realtime
from mobets.loop.rows import WIDTH
from mobets.core.model import nominal_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.reference import end_of_run
from mobets.reference_cache import cached_reference
from mobets.signals import install_interrupt_once, terminate_with_parent
from mobets.telemetry.ring import TelemetryRing


@dataclass(frozen=True)
class LoopSpec:
    """Everything the child needs, picklable."""

    cfg: MobetsConfig
    controller: str
    duration_s: float
    rate_hz: float
    dynamixel_url: str
    can_interface: str
    can_channel: str
    lockstep: bool
    ring_name: str
    ring_capacity: int
    cpu: int | None = None
    delays_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # lock-step: servos' read, write, wheels' read


@dataclass
class LoopHandle:
    """The parent's side of the loop's process."""

    proc: mp.process.BaseProcess
    conn: object  # the pipe's reading end
    stop: object  # a RawValue the loop reads every tick

    def request_stop(self) -> None:
        """The loop stops at its next tick, through deactivate, with exit "stopped"."""
        self.stop.value = 1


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


def make_loop(spec: LoopSpec, parts: LoopParts, hardware, ring: TelemetryRing, stop_request) -> ControlLoop:
    """The spec's control loop on `hardware` (configured), publishing into `ring`."""
    lc = spec.cfg.loop
    return ControlLoop(hardware, parts.controller, parts.reference, parts.robot, ring, spec.rate_hz,
                       lockstep=spec.lockstep, budget=FaultBudget(lc.max_consecutive_failures, lc.max_stale_ms / 1000.0),
                       spin_s=lc.spin_us * 1e-6, start_tolerance=lc.start_tolerance_rad,
                       approach_rate=lc.approach_rate_rad_s, stop_request=stop_request,
                       pose_feedback=pose_feedback(spec.cfg, parts.robot),
                       write_delay_s=spec.delays_s[1] if spec.lockstep and any(spec.delays_s) else None,
                       compensate_latency=lc.compensate_latency,
                       end_reason=end_of_run(spec.duration_s, spec.cfg.trajectory.duration_s))


def summary_of(result, hardware) -> dict:
    """The loop's result as the parent takes it (plain values, through the pipe)."""
    return {"exit": result.exit, "exit_reason": result.exit_reason, "ticks": result.ticks, "missed": result.missed,
            **result.stats.summary(), "cpu_s": result.cpu_s, "wall_s": result.wall_s,
            "deactivate_errors": result.deactivate_errors, "bus": hardware.counters(), "robot": hardware.found()}


def _child(spec: LoopSpec, conn, stop_request, parent_pid: int) -> None:
    install_interrupt_once()  # SIGTERM ends a run as Ctrl-C does
    terminate_with_parent(parent_pid)  # and so does the parent's death
    from mobets.hardware import RobotHardware  # the drivers are the child's alone: not imported by the parent

    ring = TelemetryRing.attach(spec.ring_name, spec.ring_capacity, WIDTH)
    hardware = None
    try:
        parts = loop_parts(spec)
        hardware = RobotHardware(spec.cfg, spec.dynamixel_url, spec.can_interface, spec.can_channel,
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


def start_loop(spec: LoopSpec) -> LoopHandle:
    """The loop's process, started."""
    ctx = mp.get_context("spawn")  # a clean interpreter: no inherited threads or locks
    parent, child = ctx.Pipe(duplex=False)
    stop = ctx.RawValue("i", 0)
    proc = ctx.Process(target=_child, args=(spec, child, stop, os.getpid()), name="mobets-loop")
    proc.start()
    child.close()
    return LoopHandle(proc, parent, stop)
