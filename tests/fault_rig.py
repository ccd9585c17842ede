"""A lock-step run with faults, in this process: the control loop on RobotHardware (the real
dynamixel-sdk and python-can slcan) over two null modems to the emulated robot, its
faults attached as `mobets emulate --fault` attaches them (firmware_mock.faults). What
`mobets run --emulate --lockstep --fault ...` gives, tick for tick (test_loop_in_process
holds that for the fault-free run), without starting three processes per case.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from mobets.core.config import MobetsConfig, load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.core.model import nominal_robot
from mobets.core.model.kinematics import Kinematics
from mobets.drivers.transport.null_modem import NullModem
from mobets.exits import exit_for
from mobets.firmware_mock.faults import attach_faults, parse_fault
from mobets.firmware_mock.links import XbeeLink, XbeeLinkConfig
from mobets.firmware_mock.lockstep import lockstep
from mobets.firmware_mock.robot import EmulatedRobot
from mobets.firmware_mock.truth import TruthFile, read_truth
from mobets.hardware import RobotHardware
from mobets.loop.failure import LoopFailure
from mobets.loop.child import loop_parts, make_loop
from mobets.loop.spec import Links, LoopSpec
from mobets.loop.rows import WIDTH
from mobets.metrics import run_metrics
from mobets.run.results import timeseries
from mobets.telemetry.ring import TelemetryRing


class NoStop:
    value = 0  # the parent's stop request, never made here


@dataclass(frozen=True)
class Outcome:
    exit: str  # as metrics.json's `exit`
    exit_code: int
    reason: str
    metrics: dict  # tracking and control, as metrics.json has them ({} if no tick ran)
    ticks: int
    counters: dict  # the bus's, as metrics.json's `bus`
    torque_on: tuple[str, ...]  # motors that could still make torque, seen from the devices
    after_watchdogs: tuple[str, ...]  # ... once every device's own watchdog has had its time

    @property
    def converged(self) -> bool:
        return self.metrics.get("tracking", {}).get("convergence_time_s") is not None

    @property
    def after_convergence_mm(self) -> tuple[float, float]:
        """(RMS, max) of the end-effector error after convergence."""
        t = self.metrics["tracking"]
        return t["ee_rms_mm_after_convergence"], t["ee_max_mm_after_convergence"]


def run_with_faults(tmp: Path, faults: tuple[str, ...], *, duration_s: float = 0.6, rate_hz: float = 250.0,
                    overrides: tuple[str, ...] = (), link: str = "serial") -> Outcome:
    cfg = load_config(overrides=overrides)
    truth_path = tmp / "truth.csv"
    robot = EmulatedRobot(cfg, load_scenario(scenario_path(cfg)), lockstep(1.0 / rate_hz),
                          truth=TruthFile(truth_path))
    endpoints = attach_faults(robot, [parse_fault(f) for f in faults])
    if link == "xbee":  # the arm's link over Zigbee radios, as `--link xbee`
        endpoints["dynamixel"] = XbeeLink(endpoints["dynamixel"], XbeeLinkConfig())
    ring = TelemetryRing.create(int(duration_s * rate_hz * 2) + 1024, WIDTH)
    try:
        with NullModem(endpoints["dynamixel"]) as arm, NullModem(endpoints["can"]) as wheels:
            spec = LoopSpec(cfg, "eso-nftsm", duration_s, rate_hz, True, ring.name, ring.capacity)
            result = _run(spec, Links(arm.url, "slcan", wheels.url), cfg, rate_hz, ring)
        rows = ring.pop()
    finally:
        ring.close()
        robot.truth.close()
    return _outcome(cfg, result, rows, read_truth(truth_path) if len(rows) else None, robot)


def _run(spec: LoopSpec, links: Links, cfg: MobetsConfig, rate_hz: float, ring: TelemetryRing) -> dict:
    hardware = RobotHardware(cfg, links.dynamixel_url, links.can_interface, links.can_channel, rate_hz=rate_hz,
                             lockstep=True)
    try:
        try:
            hardware.configure()
        except Exception as e:  # noqa: BLE001 - classified by its type, as the loop's process does
            failure = LoopFailure.of(e)
            return {"exit": failure.outcome, "exit_code": int(failure.exit_code), "exit_reason": failure.line,
                    "ticks": 0, "counters": {}}
        r = make_loop(spec, loop_parts(spec), hardware, ring, NoStop()).run()
        return {"exit": r.exit, "exit_reason": r.exit_reason, "ticks": r.ticks, "counters": hardware.counters()}
    finally:
        hardware.close()


def _outcome(cfg: MobetsConfig, result: dict, rows, truth, robot: EmulatedRobot) -> Outcome:
    on_path = rows[rows[:, 0] >= 0] if len(rows) else rows
    metrics = {}
    if len(on_path):
        ts = timeseries(on_path, truth, True, Kinematics(nominal_robot(cfg)))
        metrics = run_metrics(ts, cfg.metrics.convergence_threshold_mm)
    torque_on = tuple(k for k, on in robot.torque_states().items() if on)
    code = result["exit_code"] if "exit_code" in result else int(exit_for(result["exit"]))
    return Outcome(result["exit"], code, result["exit_reason"], metrics,
                   result["ticks"], result["counters"], torque_on, _after_watchdogs(robot))


def _after_watchdogs(robot: EmulatedRobot) -> tuple[str, ...]:
    """The motors still driving once the devices' clocks pass their watchdogs (the servos'
    2.54 s in lock-step, the boards' 1 s): what a device the host cannot reach does alone."""
    later = time.monotonic() + 3.0
    for servo in robot.servos:  # those off the bus too: a servo's clock runs unplugged
        servo.realtime_tick(later)
    for board in robot.boards:
        board.tick(later)
    servos = [f"servo_{s.id}" for s in robot.servos if s.torque_enabled and not s.bus_watchdog_tripped]
    return tuple(servos + [f"wheel_{b.config.node}" for b in robot.boards if b.enabled])
