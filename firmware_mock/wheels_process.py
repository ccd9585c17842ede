"""Real time: the wheel boards in a process of their own, beside the servos'.

The servo bus and the CAN bus are two wires. Served on two threads of one process they
shared a GIL: a SYNC that came while a servos' packet was being handled waited for it (up
to ~0.5 ms on a 2-core VM), so the boards latched that much later than the host stamped,
and the servos' replies went out late while the boards' frames were built. Here the
boards' side is a process (on two cores, a core) of its own. It meets the physics as the
servos' side does: it reads the state block and writes its two wheels' torque, holding
and enabled flags to a block of its own (physics_process.WHEELS_SIZE), which the physics
takes for those joints. The robot time at which the first control cycle began (the clock
of the CAN bus's faults) comes from the servos' side through one shared double.

    wheels = WheelsProcess(WheelsSpec(cfg, scenario, faults), physics, origin_slot).start()
    wheels.path        # the boards' pty (slcan)
    wheels.states()    # {"wheel_1": enabled, ...}, live
    wheels.stop()

Lock-step keeps both buses in one process: it coordinates their cycles, and keeps no clock.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from mobets.firmware_mock.clock import ORIGIN, ClockBlock
from mobets.firmware_mock.command_log import CommandLog
from mobets.firmware_mock.faults import attach_faults, parse_fault
from mobets.firmware_mock.physics_process import (
    START_TIMEOUT_S,
    WHEELS,
    WHEELS_SIZE,
    PhysicsProcess,
    Seqlock,
    die_with_parent,
)
from mobets.firmware_mock.pty_link import PtyLink
from mobets.firmware_mock.realtime import RealtimeClock
from mobets.firmware_mock.robot import EmulatedRobot

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.process_exit import skip_final_collection

STOP = 0  # the flag's slot
POLL_S = 0.05  # how often the child looks at its link and its parent
STOP_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class WheelsSpec:
    cfg: MobetsConfig
    scenario: ScenarioConfig
    faults: tuple[str, ...] = ()  # the CAN bus's and the boards' fault specs (--fault), parsed in the child
    fifo_priority: int | None = None  # SCHED_FIFO for the pty server, if permitted


class SharedPhysics:
    """The boards' side's view of the physics process: the latest frame, and the wheels'
    block to command. What EmulatedRobot asks of a physics handle in real time."""

    def __init__(self, state: Seqlock, wheels: CommandLog, clock: ClockBlock, enabled: Callable[[], list[bool]]):
        self._state, self._wheels, self.clock, self._enabled = state, wheels, clock, enabled
        self._out = np.zeros(WHEELS_SIZE)

    @property
    def origin(self) -> float:
        origin = self.clock[ORIGIN]  # 0 until the physics has written it
        return origin if origin > 0.0 else math.nan

    def read(self, out: np.ndarray) -> bool:
        return self._state.written() and self._state.read(out)

    def command(self, torque: np.ndarray, holding: np.ndarray) -> None:
        o = self._out
        o[:WHEELS], o[WHEELS:2 * WHEELS] = torque[:WHEELS], holding[:WHEELS]
        o[2 * WHEELS:] = self._enabled()
        self._wheels.write(o)


def _serve(spec: WheelsSpec, state: Seqlock, wheels: CommandLog, clock_name: str, origin_slot, flags, conn) -> None:
    die_with_parent()
    # A Ctrl-C reaches the whole process group: the emulator stops this process itself
    # (the STOP flag), after its own last packets, and a traceback here would say nothing.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    clock = ClockBlock.attach(clock_name, foreign=False)
    robot = EmulatedRobot(spec.cfg, spec.scenario, RealtimeClock, shared_origin=origin_slot)
    robot.clock.physics = SharedPhysics(state, wheels, clock, lambda: [b.enabled for b in robot.boards])
    robot.clock.publish_torques()  # the boards as they boot: unpowered
    endpoint = attach_faults(robot, [parse_fault(f) for f in spec.faults], buses=("can",))["can"]
    link = PtyLink(endpoint,
                   fifo_priority=spec.fifo_priority).start()
    conn.send(("port", link.path))
    parent, noted = os.getppid(), False
    try:
        while not flags[STOP] and os.getppid() == parent:
            if link.error is not None:
                conn.send(("error", f"{type(link.error).__name__}: {link.error}"))
                return
            if link.scheduling_note and not noted:
                conn.send(("note", link.scheduling_note))
                noted = True
            time.sleep(POLL_S)
    finally:
        link.stop()  # acts on what the host still sent (its last setpoints, the disable)
        with robot.lock:
            robot.clock.publish_torques()
        clock.close()
        skip_final_collection()  # the emulator's stop waits for this process's end


class WheelsProcess:
    """The parent's handle, in the place of the boards' PtyLink: path, error,
    scheduling_note, start(), stop(); and the boards' live states."""

    def __init__(self, spec: WheelsSpec, physics: PhysicsProcess, origin_slot):
        ctx = mp.get_context("spawn")
        self._block = physics.wheels_block
        self._conn, child = ctx.Pipe(duplex=False)
        self._flags = ctx.RawArray("i", 1)
        self._proc = ctx.Process(target=_serve, name="emulator-wheels", daemon=True,
                                 args=(spec, physics.state_block, physics.wheels_block, physics.clock.name,
                                       origin_slot, self._flags, child))
        self.nodes = spec.cfg.can.nodes
        self.path: str | None = None
        self._note: str | None = None
        self._error: str | None = None
        self._values = np.zeros(WHEELS_SIZE)

    def spawn(self) -> WheelsProcess:
        """Start the child; `start` then waits for its pty (the physics may start meanwhile)."""
        self._proc.start()
        return self

    def start(self) -> WheelsProcess:
        if self._proc.pid is None:
            self.spawn()
        if not self._conn.poll(START_TIMEOUT_S):
            self._proc.kill()
            raise RuntimeError(f"the emulator's wheel boards process did not start (exit code {self._proc.exitcode})")
        _, self.path = self._conn.recv()
        return self

    def _take_messages(self) -> None:
        while self._conn.poll():
            try:
                kind, text = self._conn.recv()
            except (EOFError, OSError):
                return
            if kind == "error":
                self._error = text
            elif kind == "note":
                self._note = text

    @property
    def scheduling_note(self) -> str | None:
        """What the OS refused the boards' pty server (SCHED_FIFO), once it has asked."""
        self._take_messages()
        return self._note

    @property
    def error(self) -> BaseException | None:
        """What stopped the boards' serving: its link's exception, or the process's end."""
        self._take_messages()
        if self._error is not None:
            return RuntimeError(self._error)
        if self._proc.pid is not None and not self._proc.is_alive() and not self._flags[STOP]:
            return RuntimeError(f"the wheel boards' process ended (exit code {self._proc.exitcode})")
        return None

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def wheels(self) -> np.ndarray:
        """[torque R, L, holding R, L, enabled R, L] as the boards last published them."""
        if self._block.written():
            self._block.read(self._values)
        return self._values

    def states(self) -> dict[str, bool]:
        enabled = self.wheels()[2 * WHEELS:]
        return {f"wheel_{node}": bool(on) for node, on in zip(self.nodes, enabled)}

    def stop(self) -> None:
        self._flags[STOP] = 1
        self._proc.join(STOP_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)
        self._take_messages()
