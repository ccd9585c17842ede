"""Real-time clocking: the physics runs in a process of its own (physics_process.py), on a
fixed grid of the monotonic clock, a frame of REALTIME_FRAME_S at a time.

Each packet and timer tick first takes in the latest frame (robot time, the state, due
device faults) and afterwards tells the physics the torques the devices now produce. A
device samples the robot when a request reaches it (the servos for the packets that read
them, through DynamixelBus.sample; the boards at each packet, as a SYNC latches them):
the latest frame's state moved on at its rate to that moment. A packet is thus answered at
once, never after an integration step. On a thread of this process the physics held the
GIL ~40 % of the time and a Sync Read waited ~1.3 ms for its reply.

A device that samples while the physics is behind (its process stalled: on a VM, a vCPU
preempted while the other runs) does not answer from the old frame: it integrates the
robot on from it to the request (its own bus's torques as they are now, the other joints'
and the holding friction as the frame applied them) on a twin of the plant
(~20 µs per ms of robot time), as a real robot's state is never late. Up to
MAX_CATCH_UP_S: a physics further behind has stopped, and the device answers from where
the twin got to. The age of what it answers with goes to the clock block
(clock.SampleMeter), and that age is what `emulator.max_lag_ms` bounds.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from mobets.core.plant import N, Plant
from mobets.firmware_mock.clock import MAX_SAMPLE_EXTRAPOLATION_S, REALTIME_FRAME_S, SampleMeter
from mobets.firmware_mock.physics_process import STATE_SIZE, PhysicsProcess, PhysicsSpec
from mobets.firmware_mock.pty_link import Output
from mobets.firmware_mock.robot import Coupled, EmulatedRobot

# How far past the physics' latest frame a device integrates the robot itself: VM stalls of
# 10-15 ms are common here (CI: three runs 12.8-13.1 ms behind); a physics 20 ms late has
# stopped, and what the devices answer then is that old (a planned `stall` fault says so).
MAX_CATCH_UP_S = 0.02
# The joints whose torques a bus's devices produce: the ones its own process knows afresh
# (the other bus's are the frame's).
OWN_JOINTS = {"servos": slice(2, N), "wheels": slice(0, 2)}
# A request stamped a hair before the time the twin got to (its substeps' sum) continues it.
RESTART_TOLERANCE_S = 1e-6


class RealtimeClock:
    lockstep = False
    cycles = 0  # real time has no cycles of its own: the physics keeps the wall clock
    _published_inputs: tuple | None = None  # what the last command to the physics followed from
    max_catch_up_s = MAX_CATCH_UP_S

    def __init__(self, robot: EmulatedRobot):
        self.robot = robot
        self.physics: PhysicsProcess | None = None  # once prepared (or a SharedPhysics, given)
        self.stall: tuple[float, float] | None = None  # (at, seconds): the physics stops, on purpose
        self._frame = np.empty(STATE_SIZE)
        self._meters: dict[str, SampleMeter | None] = {}
        # Integrates ahead of a late physics, for either bus's thread; continued from where
        # it got to while the physics has published nothing newer than _ahead_from.
        self._ahead, self._ahead_lock, self._ahead_from = robot.plant.twin(), threading.Lock(), math.nan
        self._frame_holding = robot.plant.holding.copy()  # the latest frame's, both buses' joints
        # (robot time, state, the devices' torques, the torques and the holding friction the
        # frame applied) of the latest frame, replaced whole under the robot's lock and read
        # without it by the buses' sampling: one tuple, so never half old.
        self.note_latest()
        robot.dynamixel.sample = self.sample_servos

    # -- a bus's traffic ---------------------------------------------------------------------
    def receive(self, endpoint: Coupled, data: bytes, now: float) -> Output:
        """The robot's lock around what both buses share (the frame taken in, the torques
        told to the physics), not around the packet's own handling: two buses are two
        wires, and a servo's reply must not wait for the wheel boards' frames."""
        robot = self.robot
        with robot.lock:
            self.take_frame()
            if endpoint.bus == "can":
                self.sample_wheels(now)
        with endpoint.bus_lock:  # the servos are sampled by their bus, for the packets that read them
            out = endpoint.inner.receive(data, now)
        with robot.lock:
            robot.note_traffic()
            self.publish_torques()
        return out

    def tick(self, endpoint: Coupled, now: float) -> Output:
        with self.robot.lock:
            self.take_frame()
        with endpoint.bus_lock:
            out = endpoint.inner.tick(now)
        with self.robot.lock:
            self.publish_torques()
        return out

    def on_control_origin(self, origin: float) -> None:
        """The first control cycle: a planned stall counts from it."""
        if self.stall is not None and self.physics is not None:
            at, seconds = self.stall
            self.physics.stall(origin + at, seconds)

    # -- the physics process -------------------------------------------------------------------
    def start(self, fifo_priority: int | None = None) -> None:
        """Start the physics process; robot time 0 is when it is up."""
        self.prepare(fifo_priority).start()

    def prepare(self, fifo_priority: int | None = None) -> PhysicsProcess:
        """The physics process, made but not started (its shared blocks exist, for another
        process to be given them first)."""
        robot = self.robot
        truth_path = None
        if robot.truth is not None:  # the physics writes the rows from here on
            robot.truth.close()
            truth_path = robot.truth.path
        with robot.lock:
            robot.load_torques()
            self.note_latest()
            self.physics = PhysicsProcess(PhysicsSpec(robot.cfg, robot.scenario, robot.plant.y.copy(),
                                                      REALTIME_FRAME_S, truth_path, fifo_priority=fifo_priority))
            self.physics.command(robot.torque, robot.plant.holding)
        return self.physics

    def stop(self) -> None:
        if self.physics is not None:
            self.physics.stop()
            with self.robot.lock:
                self.take_frame()  # the state it stopped in

    def take_frame(self) -> None:
        """Take in the physics' latest frame, if there is a new one."""
        robot = self.robot
        if self.physics is None or not self.physics.read(self._frame):
            return
        if float(self._frame[0]) == robot.t:
            return
        robot.t = t = robot.plant.load_frame(self._frame)
        self._frame_holding = Plant.frame_holding(self._frame).copy()
        self.note_latest()
        for hook in robot.on_step:
            hook(t)
        robot.sense_wheels()

    def publish_torques(self) -> None:
        """Tell the physics the torques the devices produce now. Nothing to tell when none
        of what they follow from has moved since the last time: the physics holds the
        command until the next one."""
        if self.physics is None:
            return
        inputs = self._torque_inputs()
        if inputs == self._published_inputs:
            return
        robot = self.robot
        robot.load_torques()
        self.note_latest()
        self.physics.command(robot.torque, robot.plant.holding)
        self._published_inputs = inputs

    def _torque_inputs(self) -> tuple:
        """All that the torques and the holding friction follow from: the frame (its joint
        velocities), the servos' writable registers, and each board's drive."""
        r = self.robot
        return (r.t, [d.settings_version for d in r.servos], [(b.enabled, b.setpoint_ma) for b in r.boards])

    # -- sampling ------------------------------------------------------------------------------
    def note_latest(self) -> None:
        """The snapshot the buses sample from, replaced whole (y copied: the plant rewrites
        its state in place)."""
        r = self.robot
        self._latest = (r.t, r.plant.y.copy(), r.torque, r.plant.applied_torque.copy(), self._frame_holding)

    def _sample(self, now: float, bus: str) -> tuple[np.ndarray, float, np.ndarray]:
        """The robot at `now` (time.monotonic()), when a request reached a device, as a
        board latching its counter on SYNC does; not at the physics' last frame, up to a
        frame earlier (at 12 rad/s a wheel turns 6 mrad in 0.5 ms, the mean age of a frame,
        which the host would not know of): moved on at its rate, or integrated on from a
        frame further behind (_catch_up). Returns (state, age, torques)."""
        t, y, torque, applied, holding = self._latest  # one frame's, whichever thread took it in
        origin = self.physics.origin if self.physics is not None else math.nan
        if not math.isfinite(origin):
            return y, 0.0, torque
        age, caught_up = now - origin - t, False
        if age > MAX_SAMPLE_EXTRAPOLATION_S:
            tau = applied.copy()  # rare: a stalled physics
            tau[OWN_JOINTS[bus]] = torque[OWN_JOINTS[bus]]  # this bus's devices, as they drive now
            t, y = self._catch_up(t, y, tau, holding, now - origin)
            age, caught_up = now - origin - t, True
        meter = self._meter(bus)
        if meter is not None:
            meter.note(age, caught_up)
        return y, min(max(age, -MAX_SAMPLE_EXTRAPOLATION_S), MAX_SAMPLE_EXTRAPOLATION_S), torque

    def _catch_up(self, t: float, y: np.ndarray, tau: np.ndarray, holding: np.ndarray,
                  t_wanted: float) -> tuple[float, np.ndarray]:
        """The robot at robot time t_wanted, integrated on from the frame at t (state y) with
        the torques tau and the frame's holding friction, at most max_catch_up_s past it, and
        continued from where it got to for a later request of the same stall (with the
        torques then): (the time it got to, the state there)."""
        with self._ahead_lock:
            ahead = self._ahead
            if t != self._ahead_from or ahead.t > t_wanted + RESTART_TOLERANCE_S:  # a newer frame, an older request
                ahead.t, ahead.y, self._ahead_from = t, y, t
            ahead.holding[:] = holding
            ahead.advance(min(t_wanted, t + self.max_catch_up_s) - ahead.t, tau)
            return ahead.t, ahead.y.copy()

    def _meter(self, bus: str) -> SampleMeter | None:
        if bus not in self._meters:
            block = getattr(self.physics, "clock", None)
            self._meters[bus] = SampleMeter(block, bus) if block is not None else None
        return self._meters[bus]

    def sample_servos(self, now: float) -> None:
        """The servos sample at `now`: the Dynamixel bus calls this before a packet that
        reads them, holding its lock (so it takes no lock of the robot's: see _latest)."""
        y, age, torque = self._sample(now, "servos")
        for i, a in enumerate(self.robot.actuators):
            a.sense(y[2 + i] + age * y[N + 2 + i], y[N + 2 + i], torque[2 + i])

    def sample_wheels(self, now: float) -> None:
        """The boards sample at `now`, when a packet reaches them (a SYNC latches them)."""
        y, age, _ = self._sample(now, "wheels")
        for k, b in enumerate(self.robot.boards):
            b.set_wheel_state(y[k] + age * y[N + k], y[N + k])
