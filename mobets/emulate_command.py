"""`mobets emulate`: the emulator as a process of its own, serving until a signal."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from mobets import log
from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.emulation import EmulationRequest
from mobets.emulator_registry import RunningEmulator, register, unregister
from mobets.emulator_watch import StandaloneWatch
from mobets.exits import Exit
from mobets.firmware_mock.emulator import Emulator
from mobets.signals import stop_event


def run_emulate(cfg: MobetsConfig, scenario: ScenarioConfig, request: EmulationRequest, truth_path: Path | None,
                print_ports: bool, status_path: Path | None = None, own_watch: bool = True) -> int:
    options = request.options(truth_path)
    # The two buses are served on two threads: with CPython's 5 ms switch interval, one
    # busy with a packet could keep the other's waiting reply out for that long.
    sys.setswitchinterval(0.0002)
    stop = stop_event()
    say = log.get("emulate")
    emulator = Emulator(cfg, scenario, options).start()
    watch = StandaloneWatch(emulator, cfg.emulator.max_lag_ms) if own_watch else None
    try:
        # so that `mobets ports` lists this emulator and the options to reach it
        register(RunningEmulator(os.getpid(), emulator.ports["dynamixel"], emulator.ports["can"],
                                 emulator.robot.protocol, options.link, options.lockstep))
        if print_ports:
            print(json.dumps({**emulator.ports, **emulator.clock_handles()}), flush=True)
        else:
            say.info(f"Dynamixel (Protocol {emulator.robot.protocol}.0) on {emulator.ports['dynamixel']}, "
                     f"wheel boards (SLCAN) on {emulator.ports['can']}; Ctrl-C stops")
        said: set[str] = set()
        while not stop.wait(0.05):
            warning = watch.poll() if watch is not None else None
            if warning is not None:
                say.warning(warning)
            for note in emulator.scheduling_notes() - said:
                say.info(note)
                said.add(note)
            if emulator.error is not None:
                say.error(emulator.error)
                return 1
    finally:
        unregister(os.getpid())
        lag = watch.status() if watch is not None else {}
        if watch is not None:
            watch.close()
        emulator.stop()
    states = emulator.torque_states()
    on = [k for k, v in states.items() if v]
    if status_path is not None:
        physics = emulator.robot.clock.physics
        status_path.write_text(json.dumps({"robot_time_s": emulator.robot.t, "cycles": emulator.robot.clock.cycles,
                                           "torque_on": states,
                                           "realtime_lag_ms": physics.lag if physics is not None else None,
                                           **lag}) + "\n")
    stopped = f"stopped at robot time {emulator.robot.t:.3f} s; torque on: {', '.join(on) if on else 'none'}"
    if on:
        say.warning(stopped)  # a motor still driving when the emulator stops is news
    else:
        say.info(stopped)
    return Exit.INTERRUPTED  # it serves until a signal stops it: Ctrl-C or SIGTERM, as the README's table says
