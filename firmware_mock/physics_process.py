"""Real time: the robot's physics on the monotonic clock, in a process of its own.

The emulated devices answer packets on threads that share one GIL. When the physics ran
on a thread beside them it held that GIL ~40% of the time (an RK4 substep of the reduced
dynamics costs ~130 us of Python), and a Sync Read waited ~1.3 ms for its reply. Here it
has a core of its own. The two sides meet in two small shared-memory blocks, each guarded
by a sequence count (a seqlock: the writer makes the count odd while it writes, a reader
retries until it reads the same even count before and after):

- the command, written by the devices: the torque each motor produces and the holding
  friction of the unpowered ones;
- the state, written by the physics after every frame: robot time, the plant's state, and
  the total disturbance f over the frame.

The physics advances in frames of `frame_s` on the grid origin + k frame_s, with the
command it reads at each frame's start; a frame it wakes up late for is caught up in
whole frames. It writes the ground truth itself, one row per frame.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_mock.plant import N
from mobets.config import MobetsConfig, ScenarioConfig

STATE_SIZE = 1 + (2 * N + 3) + N  # t, y = [theta, theta_dot, pose], f
COMMAND_SIZE = 2 * N  # torque, holding
NICE = 5
STARTED, STOP = 0, 1  # the flags' slots
START_TIMEOUT_S = 60.0  # the child imports pinocchio and builds two models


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


def _serve(spec: PhysicsSpec, command: Seqlock, state: Seqlock, flags) -> None:
    from firmware_mock.robot import build_plant  # the child's own models
    from firmware_mock.truth import TruthFile

    import os
    os.nice(NICE)
    plant = build_plant(spec.cfg, spec.scenario)
    plant.y = np.array(spec.y0, dtype=float)
    truth = TruthFile(spec.truth_path, append=True) if spec.truth_path is not None else None
    cmd, scratch = np.zeros(COMMAND_SIZE), np.zeros(COMMAND_SIZE)
    out = np.empty(STATE_SIZE)
    h = spec.frame_s
    try:
        origin = time.monotonic()  # robot time 0
        flags[STARTED] = 1
        k = 0
        while not flags[STOP]:
            due = int((time.monotonic() - origin) / h) - k
            if due <= 0:
                time.sleep(max(0.0, origin + (k + 1) * h - time.monotonic()))
                continue
            for _ in range(due):
                if command.written() and command.read(scratch):
                    cmd[:] = scratch  # else the devices' side died mid-write: keep the last
                plant.holding[:] = cmd[N:]
                plant.advance(h, cmd[:N])
                k += 1
                t = k * h
                out[0], out[1:1 + 2 * N + 3], out[1 + 2 * N + 3:] = t, plant.y, plant.total_disturbance
                state.write(out)
                if truth is not None:
                    truth(t, plant.theta, plant.theta_dot, plant.pose, plant.applied_torque, plant.total_disturbance)
    finally:
        if truth is not None:
            truth.close()


class PhysicsProcess:
    """The parent's handle: start(), command(), read(), stop()."""

    def __init__(self, spec: PhysicsSpec):
        ctx = mp.get_context("spawn")  # a clean interpreter: no inherited threads or locks
        self.command_block = Seqlock(ctx, COMMAND_SIZE)
        self.state_block = Seqlock(ctx, STATE_SIZE)
        # Plain shared flags, not multiprocessing Events: a child killed inside Event.wait
        # leaves the Event's condition waiting for it, and the next set() hangs.
        self._flags = ctx.RawArray("i", 2)
        self._proc = ctx.Process(target=_serve, args=(spec, self.command_block, self.state_block, self._flags),
                                 name="emulator-physics", daemon=True)
        self._command = np.zeros(COMMAND_SIZE)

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
    def alive(self) -> bool:
        return self._proc.is_alive()

    def command(self, torque: np.ndarray, holding: np.ndarray) -> None:
        c = self._command
        c[:N], c[N:] = torque, holding
        self.command_block.write(c)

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
