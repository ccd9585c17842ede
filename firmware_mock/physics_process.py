"""Real time: the robot's physics on the monotonic clock, in a process of its own.

The emulated devices answer packets on threads that share one GIL. When the physics ran
on a thread beside them it held that GIL ~40% of the time (an RK4 substep of the reduced
dynamics costs ~130 us of Python), and a Sync Read waited ~1.3 ms for its reply. Here it
has a core of its own. The two sides meet in shared memory:

- the command, written by the devices: the torque each motor produces and the holding
  friction of the unpowered ones; in real time the wheel boards run in a process of their
  own (wheels_process.py) and write their two wheels' part to a log of their own
  (torque, holding, enabled: WHEELS_SIZE), which overrides the command's once written.
  Both are logs of commands, each stamped with the time it was given (command_log.py);
- the state, written by the physics after every frame: robot time, the plant's state, and
  the total disturbance f over the frame, in a block guarded by a sequence count (a
  seqlock: the writer makes the count odd while it writes, a reader retries until it
  reads the same even count before and after).

The physics advances in frames of `frame_s` on the grid origin + k frame_s, each with the
command in force at the frame's end on the wall clock; a frame it wakes up late for is
caught up in whole frames, with the commands as they were then, not the latest. Each
frame's lag behind the wall clock goes to a ClockBlock (clock.py). It writes the ground
truth itself, one binary row per frame (a CSV row costs ~30 µs of
formatting, more than the frame's physics); the rows become CSV when it stops. The frame
loop runs SCHED_FIFO where permitted: the robot it plays never waits for a core.
"""

from __future__ import annotations

import ctypes
import math
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from mobets.firmware_mock.clock import ORIGIN, PID, ClockBlock, LagMeter
from mobets.firmware_mock.command_log import CommandLog
from mobets.core.plant import FRAME_SIZE, N, Plant
from mobets.firmware_mock.truth import RawTruth, append_raw_rows

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.process_exit import skip_final_collection

STATE_SIZE = FRAME_SIZE  # the state block holds one frame: t, y = [theta, theta_dot, pose], f, tau
# torque, holding, and a stall: at robot time STALL_AT the process stops for STALL_S (a
# starved process, on purpose: the `stall` fault)
COMMAND_SIZE = 2 * N + 2
STALL_AT, STALL_S = 2 * N, 2 * N + 1
WHEELS = 2  # the platform's two wheels: joints 0 and 1
WHEELS_SIZE = 3 * WHEELS  # their torque, holding and enabled flags, from the wheel boards' process
STARTED, STOP = 0, 1  # the flags' slots
PR_SET_PDEATHSIG = 1  # linux/prctl.h
START_TIMEOUT_S = 60.0  # the child imports pinocchio, builds two models and loads the compiled plant


class Seqlock:
    """A block of doubles in shared memory with one writer, read whole or not at all."""

    def __init__(self, ctx, size: int):
        self.size = size
        self.raw = ctx.RawArray("d", size + 1)
        self._view: np.ndarray | None = None

    def __getstate__(self):  # the view is per process
        return {"size": self.size, "raw": self.raw, "_view": None}

    @property
    def view(self) -> np.ndarray:
        if self._view is None:
            self._view = np.frombuffer(self.raw, dtype=np.float64)
        return self._view

    def write(self, values: np.ndarray) -> None:
        v = self.view
        v[0] += 1.0
        v[1:] = values
        v[0] += 1.0

    def read(self, out: np.ndarray, tries: int = 100_000) -> bool:
        """Copy the block into `out`. False if no whole copy came in `tries`: only a
        writer that died half-way leaves the count odd for that long."""
        v = self.view
        for _ in range(tries):
            before = v[0]
            if before % 2.0 == 0.0:
                out[:] = v[1:]
                if v[0] == before:
                    return True
        return False

    def written(self) -> bool:
        return self.view[0] > 0.0


@dataclass(frozen=True)
class PhysicsSpec:
    cfg: MobetsConfig
    scenario: ScenarioConfig
    y0: np.ndarray
    frame_s: float
    truth_path: Path | None  # appended to: the start row is already there
    clock_name: str | None = None  # the ClockBlock the lag goes to
    fifo_priority: int | None = None  # SCHED_FIFO for the frame loop, if permitted


def die_with_parent() -> None:
    """A child (the physics, the wheel boards) left running by a killed emulator holds the
    emulator's stdout and stderr (whoever waits for their end waits for ever) and a core.
    Linux sends it SIGKILL when the emulator dies; its loop also checks its parent, for
    other systems. Its stdout was never its own: it prints nothing."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)


def _enter_fifo(priority: int | None) -> None:
    """A robot's physics never waits for a core. At ~3 % of one it can take SCHED_FIFO
    without starving anything; if the system refuses, the lag says what that cost."""
    if priority is None:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError):
        os.nice(5)  # ordinary, then: at least behind the pty servers


class _FrameLoop:
    """The child's state: the plant, the command it holds, the frame it publishes."""

    def __init__(self, spec: PhysicsSpec, command: CommandLog, wheels: CommandLog, state: Seqlock, flags, truth):
        self.plant = Plant.from_config(spec.cfg, spec.scenario)
        self.plant.y = np.array(spec.y0, dtype=float)
        self.command, self.wheels, self.state, self.flags, self.truth = command, wheels, state, flags, truth
        self.h = spec.frame_s
        self.cmd = np.zeros(COMMAND_SIZE)
        self.wheel_scratch = np.zeros(WHEELS_SIZE)
        self.cmd[STALL_AT] = math.inf
        self.out = np.empty(STATE_SIZE)
        self.stalled = False

    def step(self, k: int, end_at: float = math.inf) -> float:
        """Frame k: integrate it with the command in force at `end_at` (its end on the
        monotonic clock), publish the state at its end."""
        # a log's read leaves its output as it was when nothing was written, and whole
        # otherwise (command_log.py): the command is read straight into the one held
        self.command.read_at(end_at, self.cmd)
        plant, cmd, out = self.plant, self.cmd, self.out
        if self.wheels.read_at(end_at, self.wheel_scratch):  # the boards' own process commands the wheels
            cmd[:WHEELS], cmd[N:N + WHEELS] = self.wheel_scratch[:WHEELS], self.wheel_scratch[WHEELS:2 * WHEELS]
        if not self.stalled and k * self.h >= cmd[STALL_AT]:
            self.stalled = True
            time.sleep(cmd[STALL_S])
        plant.holding[:] = cmd[N:2 * N]
        plant.advance(self.h, cmd[:N])
        t = (k + 1) * self.h
        plant.to_frame(t, out)
        self.state.write(out)
        if self.truth is not None:
            self.truth(t, plant.y, plant.applied_torque, plant.total_disturbance)
        return t

    def run(self, meter: LagMeter, origin: float) -> None:
        """Frames on the grid origin + k h until told to stop, or until the emulator that
        started it is gone (killed: nobody would stop it); late frames caught up whole."""
        h, k = self.h, 0
        parent = os.getppid()
        while not self.flags[STOP] and os.getppid() == parent:
            due = int((time.monotonic() - origin) / h) - k
            if due <= 0:
                time.sleep(max(0.0, origin + (k + 1) * h - time.monotonic()))
                continue
            for _ in range(due):
                t = self.step(k, origin + (k + 1) * h)
                k += 1
                meter.frame(time.monotonic(), t)


def _serve(spec: PhysicsSpec, command: CommandLog, wheels: CommandLog, state: Seqlock, flags) -> None:
    die_with_parent()
    # A Ctrl-C reaches the whole process group: the emulator stops the physics itself (its
    # STOP flag), after the links' last packets; a KeyboardInterrupt here printed a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    truth = RawTruth(spec.truth_path) if spec.truth_path is not None else None
    block = ClockBlock.attach(spec.clock_name, foreign=False) if spec.clock_name is not None else None
    try:
        frames = _FrameLoop(spec, command, wheels, state, flags, truth)
        _enter_fifo(spec.fifo_priority)
        if block is not None:
            block[PID] = os.getpid()
        origin = time.monotonic()  # robot time 0
        meter = LagMeter(block, origin)
        flags[STARTED] = 1
        try:
            frames.run(meter, origin)
        finally:
            meter.finish()
    finally:
        if truth is not None:
            truth.close()
        if block is not None:
            block.close()
        skip_final_collection()  # the emulator's stop waits for this process's end


class PhysicsProcess:
    """The parent's handle: start(), command(), read(), stop(), and the lag figures."""

    def __init__(self, spec: PhysicsSpec):
        ctx = mp.get_context("spawn")  # a clean interpreter: no inherited threads or locks
        self.clock = ClockBlock.create()
        self.truth_path = spec.truth_path
        spec = replace(spec, clock_name=self.clock.name)
        self.command_block = CommandLog(ctx, COMMAND_SIZE)
        self.wheels_block = CommandLog(ctx, WHEELS_SIZE)  # written by the wheel boards' process, if any
        self.state_block = Seqlock(ctx, STATE_SIZE)
        # Plain shared flags, not multiprocessing Events: a child killed inside Event.wait
        # leaves the Event's condition waiting for it, and the next set() hangs.
        self._flags = ctx.RawArray("i", 2)
        self._proc = ctx.Process(target=_serve, args=(spec, self.command_block, self.wheels_block, self.state_block,
                                                      self._flags),
                                 name="emulator-physics", daemon=True)
        self._command = np.zeros(COMMAND_SIZE)
        self._command[STALL_AT] = math.inf
        self.lag: dict | None = None  # the lag figures, once stopped

    def start(self) -> PhysicsProcess:
        self._proc.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self._flags[STARTED]:
            time.sleep(0.01)
            if not self._proc.is_alive() or time.monotonic() > deadline:
                self._proc.kill()
                raise RuntimeError(f"the emulator's physics process did not start (exit code {self._proc.exitcode})")
        return self

    @property
    def origin(self) -> float:
        """time.monotonic() at robot time 0 (NaN until the physics has started, or once stopped)."""
        return float(self.clock[ORIGIN]) if self.clock is not None and self._flags[STARTED] else math.nan

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def command(self, torque: np.ndarray, holding: np.ndarray) -> None:
        c = self._command
        c[:N], c[N:2 * N] = torque, holding
        self.command_block.write(c)

    def stall(self, at_robot_time: float, seconds: float) -> None:
        """Have the process stop for `seconds` once robot time reaches `at_robot_time`."""
        self._command[STALL_AT], self._command[STALL_S] = at_robot_time, seconds
        self.command_block.write(self._command)

    def read(self, out: np.ndarray) -> bool:
        """The latest state into `out` (STATE_SIZE); False before the first frame, or if
        the physics died while writing one."""
        return self.state_block.written() and self.state_block.read(out)

    def stop(self, timeout: float = 5.0) -> None:
        self._flags[STOP] = 1
        self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)
        if self.clock is not None:
            self.lag = self.clock.figures()
            self.clock.close()
            self.clock = None
        if self.truth_path is not None:
            append_raw_rows(self.truth_path)
