"""What the emulator is asked for, defined once.

`mobets run --emulate` builds an `EmulationRequest` from its options and starts the child
`mobets emulate` with `argv()`; `mobets emulate` parses the same options (one click
decorator, `mobets.cli.options.emulation_options`) back into an equal request, and hands it whole
to the device side as `EmulatorOptions`. tests/test_emulation_request.py holds the round
trip.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mobets.firmware_mock.delays import Delays

if TYPE_CHECKING:  # the device side: the host's `run` asks for an emulator without importing one
    from mobets.firmware_mock.emulator import EmulatorOptions

SERVER_FIFO_PRIORITY = 40  # below the control loop's 50: the host's deadline comes first
PHYSICS_FIFO_PRIORITY = 45  # above the servers: a frame costs ~25 µs, a server's packet ~0.5 ms


@dataclass(frozen=True)
class EmulationRequest:
    config_path: Path | None = None  # None: the shipped configuration
    scenario_path: Path | None = None  # None: the one the configuration names
    overrides: tuple[str, ...] = ()  # --set KEY=VALUE: the emulated robot gets the host's
    protocol: int | None = None  # None: dynamixel.protocol
    link: str = "serial"  # "serial" | "xbee"
    faults: tuple[str, ...] = ()
    lockstep: bool = False
    rate_hz: float | None = None  # the control rate (lock-step's period); None: loop.rate_hz
    wire_time: bool = True  # False: the servos' replies leave at once (benchmarks; lock-step never times them)
    latency_ms: tuple[float, ...] | None = None  # lock-step: READ,WRITE[,WHEELS] of a real-time loop
    servos: tuple[str, ...] = ()  # --servo: servos that differ from the configuration, or spares

    def argv(self) -> list[str]:
        """The `mobets emulate` options that ask for this request."""
        args = ["--link", self.link]
        if self.rate_hz is not None:
            args += ["--rate", repr(self.rate_hz)]
        if self.config_path is not None:
            args += ["--config", str(self.config_path)]
        if self.scenario_path is not None:
            args += ["--scenario", str(self.scenario_path)]
        if self.protocol is not None:
            args += ["--protocol", str(self.protocol)]
        if self.lockstep:
            args.append("--lockstep")
        if not self.wire_time:
            args.append("--no-wire-time")
        if self.latency_ms:
            args += ["--latency-ms", ",".join(map(repr, self.latency_ms))]
        for spec in self.faults:
            args += ["--fault", spec]
        for spec in self.servos:
            args += ["--servo", spec]
        for override in self.overrides:
            args += ["--set", override]
        return args

    @property
    def delays(self) -> Delays:
        """Lock-step's played delays (none unless --latency-ms gave them)."""
        return Delays(*(ms / 1000.0 for ms in self.latency_ms)) if self.latency_ms else Delays()

    @property
    def delays_s(self) -> tuple[float, float, float]:
        """(servos' read, write, wheels' read) in s, for the host's loop to stamp its rows."""
        d = self.delays
        return d.read_s, d.write_s, d.wheels_s

    def options(self, truth_path: Path | None = None) -> EmulatorOptions:
        """The device side's settings. In real time the servers and the physics ask for
        SCHED_FIFO; lock-step waits for the loop anyway."""
        from mobets.firmware_mock.emulator import EmulatorOptions

        realtime = not self.lockstep
        return EmulatorOptions(protocol=self.protocol, link=self.link, faults=self.faults, lockstep=self.lockstep,
                               rate_hz=self.rate_hz, truth_path=truth_path, wire_time=self.wire_time,
                               fifo_priority=SERVER_FIFO_PRIORITY if realtime else None,
                               physics_fifo_priority=PHYSICS_FIFO_PRIORITY if realtime else None,
                               delays=self.delays, servos=self.servos)
