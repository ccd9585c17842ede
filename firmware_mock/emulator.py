"""The emulator: the emulated robot served on two ptys, with its link model and faults.

    emulator = Emulator(cfg, scenario, EmulatorOptions(...)).start()
    emulator.ports   # {"dynamixel": "/dev/pts/N", "can": "/dev/pts/M"}
    ...
    emulator.stop()  # flushes the ground truth

The ptys take the unmodified dynamixel-sdk PortHandler and python-can's slcan interface:
any Dynamixel tool can be pointed at the "dynamixel" port.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

from mobets.firmware_mock.faults import FaultSpecError, attach_faults, on_the_boards_side, parse_fault
from mobets.firmware_mock.links import XbeeLink, XbeeLinkConfig
from mobets.firmware_mock.servo_variants import parse_servo
from mobets.firmware_mock.pty_link import PtyLink
from mobets.firmware_mock.lockstep import Delays, lockstep
from mobets.firmware_mock.realtime import RealtimeClock
from mobets.firmware_mock.robot import EmulatedRobot
from mobets.firmware_mock.truth import TruthFile
from mobets.firmware_mock.wheels_process import WHEELS, WheelsProcess, WheelsSpec

from mobets.core.config import ConfigError, MobetsConfig
from mobets.core.scenario import ScenarioConfig


@dataclass(frozen=True)
class EmulatorOptions:
    protocol: int | None = None  # None: the configuration's
    link: str = "serial"  # "serial" | "xbee"
    faults: tuple[str, ...] = ()
    lockstep: bool = False
    rate_hz: float | None = None  # lock-step period; None: loop.rate_hz
    truth_path: Path | None = None
    xbee: XbeeLinkConfig = XbeeLinkConfig()
    # False: the servos' replies leave at once (no wire time at the baud). Lock-step never
    # times either bus: its plant waits for the host, so wire time there only waits the wall
    # clock out; a real-time loop's delays reach it as `delays` instead.
    wire_time: bool = True
    fifo_priority: int | None = None  # SCHED_FIFO for the pty servers (real time), if permitted
    physics_fifo_priority: int | None = None  # and for the physics' frame loop
    delays: Delays = Delays()  # lock-step: a real-time loop's delays, played every cycle
    servos: tuple[str, ...] = ()  # --servo specs: servos that differ from the configuration, or spares


class Emulator:
    def __init__(self, cfg: MobetsConfig, scenario: ScenarioConfig, options: EmulatorOptions = EmulatorOptions()):
        if options.link not in ("serial", "xbee"):
            raise ValueError(f"link must be 'serial' or 'xbee', not {options.link!r}")
        faults = [parse_fault(s) for s in options.faults]
        for spec, fault in zip(options.faults, faults):
            if fault.id is not None and fault.id not in cfg.dynamixel.ids:
                raise FaultSpecError(f"--fault {spec!r}: no servo has id {fault.id}; the bus has "
                                     f"{', '.join(map(str, cfg.dynamixel.ids))}")
        variants = tuple(parse_servo(spec) for spec in options.servos)
        self.options = options
        self.truth = TruthFile(options.truth_path) if options.truth_path is not None else None
        rate = options.rate_hz or cfg.loop.rate_hz
        if not options.delays.none:
            try:
                options.delays.check(1.0 / rate)
            except ValueError as e:
                raise ConfigError(f"--latency-ms at {rate:g} Hz: {e}") from None
        clocking = lockstep(1.0 / rate, options.delays) if options.lockstep else RealtimeClock
        self.robot = EmulatedRobot(cfg, scenario, clocking, truth=self.truth, protocol=options.protocol,
                                   servo_variants=variants)
        if not options.wire_time or options.lockstep:
            self.robot.dynamixel.timing_baud = math.inf
        if options.lockstep:
            self.robot.can.bus.timed = False
        stalls = [f for f in faults if f.kind == "stall"]
        if stalls and (options.lockstep or len(stalls) > 1):
            raise FaultSpecError("--fault stall: one stall, and in real time only (lock-step has no clock to fall behind)")
        if stalls:
            self.robot.clock.stall = (stalls[0].start, stalls[0].ms / 1000.0)
        self.links: dict[str, PtyLink | WheelsProcess] = {}
        self.wheels: WheelsProcess | None = None
        buses = ("dynamixel", "can")
        if not options.lockstep:  # the boards get a process of their own at start (wheels_process.py)
            buses = ("dynamixel",)
            self.robot.shared_origin = mp.get_context("spawn").RawArray("d", [math.nan])
            self._wheels_spec = WheelsSpec(cfg, scenario, tuple(spec for spec, f in zip(options.faults, faults)
                                                                if on_the_boards_side(f)),
                                           options.fifo_priority)
        for name, endpoint in attach_faults(self.robot, faults, buses).items():
            if options.link == "xbee" and name == "dynamixel":  # the paper's arm ran over Zigbee
                endpoint = XbeeLink(endpoint, options.xbee)
            # on a serial adapter the host's UART is the bus: its rate is the bus's (over
            # Zigbee the host talks to its radio, whose rate is no servo's business)
            follow = self.robot.dynamixel.set_line_baud if name == "dynamixel" and options.link == "serial" else None
            self.links[name] = PtyLink(endpoint, fifo_priority=options.fifo_priority, on_line_speed=follow)
        if options.lockstep:
            self.robot.clock.boards_input_pending = self.links["can"].input_pending

    @property
    def ports(self) -> dict[str, str]:
        return {name: link.path for name, link in self.links.items()}

    @property
    def error(self) -> str | None:
        """What stopped serving, if anything has: a link's exception, or the physics."""
        for link in self.links.values():
            if link.error is not None:
                return f"{type(link.error).__name__}: {link.error}"
        physics = self.robot.clock.physics
        if physics is not None and not physics.alive:
            return "the physics process ended; the robot no longer moves"
        return None

    def clock_handles(self) -> dict:
        """Real time: where a host finds the physics' lag (its ClockBlock) and its process."""
        physics = self.robot.clock.physics
        if physics is None or physics.clock is None:
            return {}
        return {"clock": physics.clock.name, "physics_pid": physics.pid,
                "wheels_pid": self.wheels.pid if self.wheels is not None else None}

    def scheduling_notes(self) -> set[str]:
        """What the OS refused the pty servers (SCHED_FIFO), once their threads have asked."""
        return {link.scheduling_note for link in self.links.values() if link.scheduling_note}

    def start(self) -> Emulator:
        for link in self.links.values():
            link.start()
        if not self.options.lockstep:
            physics = self.robot.clock.prepare(self.options.physics_fifo_priority)
            self.wheels = WheelsProcess(self._wheels_spec, physics, self.robot.shared_origin).spawn()
            physics.start()  # the two children start side by side
            self.links["can"] = self.wheels.start()
        return self

    def torque_states(self) -> dict[str, bool]:
        """Which motors could produce torque now, as seen from the devices' side."""
        states = self.robot.torque_states()
        if self.wheels is not None:
            states.update(self.wheels.states())
        return states

    def applied_torque(self) -> list[float]:
        """[tau_R, tau_L, tau_1, tau_2, tau_3] that the devices produce now."""
        tau = list(self.robot.applied_torque())
        if self.wheels is not None:
            tau[:WHEELS] = self.wheels.wheels()[:WHEELS]
        return tau

    def stop(self) -> None:
        # The links first: the packets they still hold (the host's last torque off) are
        # acted on while the robot is still whole.
        for link in self.links.values():
            link.stop()
        self.robot.clock.stop()
        if self.truth is not None:
            self.truth.close()

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
