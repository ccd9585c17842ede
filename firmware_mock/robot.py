"""The emulated robot: the true robot's physics behind three MX-64s and two wheel boards.

Both buses are endpoints a PtyLink serves, each on its own thread; one lock makes each
call (a host packet arriving, a timer tick) see the devices and the physics together. In
real time the Emulator serves the wheel boards from a process of their own
(wheels_process.py, with an EmulatedRobot of its own for their side): two wires, no GIL
between them.

Two ways to advance the physics:
- real time: the physics runs in a process of its own (physics_process.py), on a fixed
  grid of the monotonic clock, a frame of REALTIME_FRAME_S at a time (in RK4 substeps of
  `simulation.plant_max_step_s`). Each packet and timer tick here first takes in the
  latest frame (robot time, the state, due device faults) and afterwards tells the
  physics the torques the devices now produce. The servos' registers are refreshed when
  a packet comes to read them (DynamixelBus.sample), the boards' at each packet. A packet is thus answered at once from a state at most a
  frame (plus a wake-up) old. On a thread of this process the physics held the GIL ~40%
  of the time and a Sync Read waited ~1.3 ms for its reply;
- lock-step: the plant advances by exactly one control period once the setpoints of every
  bus for that cycle have arrived (a Goal Current or Goal Torque in a Sync Write to each
  servo, and a setpoint to each wheel board). Nothing else moves it, so a run is repeatable. A bus
  whose setpoints are in waits, before it serves more traffic, for the other bus to
  finish the cycle: the two ptys are served on two threads, and the host's next read on
  one must not overtake its last write on the other.
After each advance, the sensors of every device are refreshed from the new state.

Ground truth (the true state, torques and the total disturbance f) goes to a side
channel, never into the protocol.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from mobets.firmware_mock.actuators import Mount, Mx64Actuator
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.physics_process import STATE_SIZE, PhysicsProcess, PhysicsSpec
from mobets.core.plant import N, Plant
from mobets.firmware_mock.pty_link import Output
from mobets.firmware_mock.truth import TruthFile
from mobets.firmware_mock.wheels import BoardConfig, SlcanAdapter, WheelBoard

from mobets.core.config import MobetsConfig, ScenarioConfig

GOAL_ADDRESS = {2: 102, 1: 71}  # Goal Current (P2), Goal Torque (P1)
REALTIME_FRAME_S = 0.001  # the physics' frame in real time: the devices sample between frames
# A device samples when a request reaches it: the latest frame's state moved on at its
# rate over the time since. Never further than two frames: later than that, the physics
# itself is behind, which its lag watch reports.
MAX_SAMPLE_EXTRAPOLATION_S = 2 * REALTIME_FRAME_S
LOCKSTEP_WAIT_S = 1.0  # past this a bus stops waiting for the other (a host using only one)



class _PhysicalMx64(Mx64):
    goal_writes = 0  # setpoints received by group write: a control cycle's, not set-up's


class _CycleBus(DynamixelBus):
    """A bus that notes which servos got their setpoint in a Sync or Bulk Write.

    The loop sends its setpoints that way; set-up and shutdown write one servo at a time,
    so they never complete a lock-step cycle by themselves."""

    def _group_write(self, writes):
        super()._group_write(writes)
        goal = GOAL_ADDRESS[self.protocol]
        devices = self.devices_by_id
        for dxl_id, address, data in writes:
            if address <= goal < address + len(data) and dxl_id in devices:
                devices[dxl_id].goal_writes += 1


@dataclass(frozen=True)
class Delays:
    """A real-time loop's delays, for lock-step to play them: each within one period."""

    read_s: float = 0.0  # the servos' state is this old at the tick
    write_s: float = 0.0  # the tick's torque acts from this long after it
    wheel_read_s: float | None = None  # the boards' state this old (None: read_s)

    @property
    def wheels_s(self) -> float:
        return self.read_s if self.wheel_read_s is None else self.wheel_read_s

    @property
    def none(self) -> bool:
        return self.read_s == self.write_s == self.wheels_s == 0.0

    def check(self, period_s: float) -> None:
        for name, value in (("read", self.read_s), ("write", self.write_s), ("wheels' read", self.wheels_s)):
            if not 0.0 <= value < period_s:
                raise ValueError(f"the {name} delay {1e3 * value:g} ms must lie in [0, {1e3 * period_s:g}) ms, "
                                 "within one period of the rate")


class EmulatedRobot:
    _published_inputs: tuple | None = None  # real time: what the last command to the physics followed from

    def __init__(self, cfg: MobetsConfig, scenario: ScenarioConfig, *, lockstep: bool = False,
                 period_s: float | None = None, truth: TruthFile | None = None, protocol: int | None = None,
                 delays: Delays = Delays(), shared_origin=None):
        self.cfg = cfg
        self.scenario = scenario
        self.lockstep = lockstep
        self.period_s = period_s if period_s is not None else 1.0 / cfg.loop.rate_hz
        self.truth = truth
        self.lock = threading.RLock()
        self._cycle_done = threading.Condition(self.lock)
        self.plant = Plant.at_start(cfg, scenario)

        bus_cfg = cfg.dynamixel
        self.protocol = protocol if protocol is not None else bus_cfg.protocol
        self.servos = [_PhysicalMx64(self.protocol, i, bus_cfg.baud) for i in bus_cfg.ids]
        self.actuators = [Mx64Actuator(d, cfg.actuators.arm, Mount(z, s))
                          for d, z, s in zip(self.servos, bus_cfg.zero_counts, bus_cfg.directions)]
        self.dynamixel = _CycleBus(self.protocol, self.servos, bus_cfg.baud)
        self.boards = [WheelBoard(BoardConfig.from_actuator(n, cfg.actuators.wheel)) for n in cfg.can.nodes]
        self.can = SlcanAdapter(self.boards, bitrate=cfg.can.bitrate)

        self.t = 0.0  # robot time: seconds of physics integrated so far
        self.on_step: list[Callable[[float], None]] = []  # e.g. device faults due at a time
        self.physics: PhysicsProcess | None = None  # real time, once started
        self.stall: tuple[float, float] | None = None  # (at, seconds): the physics stops, on purpose
        self.delays = delays
        self.control_origin: float | None = None  # robot time of the first control cycle
        # Real time with the wheel boards in a process of their own: a shared double (NaN
        # until then) through which the servos' side tells it that time (the fault clock).
        self.shared_origin = shared_origin
        self._frame = np.empty(STATE_SIZE)
        self._cycle_marks = self._setpoint_marks()
        self._gave_up: set[str] = set()  # buses that waited LOCKSTEP_WAIT_S this cycle
        self.cycles = 0
        self.torque = np.zeros(5)
        # Real time: (robot time, state, torques) of the latest frame, replaced whole under
        # `lock` and read without it by the buses' sampling: one tuple, so never half old.
        self._note_latest()
        if not lockstep:  # lock-step senses after each step instead
            self.dynamixel.sample = self.sample_servos
        self.sense()
        if truth is not None:  # the start, so that row k is the state after k periods
            p = self.plant
            truth(0.0, p.y, self.torque, np.full(5, np.nan))

    # -- the two endpoints a PtyLink serves ------------------------------------------------
    def dynamixel_endpoint(self) -> _Coupled:
        return _Coupled(self, self.dynamixel, "dynamixel")

    def can_endpoint(self) -> _Coupled:
        return _Coupled(self, self.can, "can")

    # -- physics -------------------------------------------------------------------------
    def applied_torque(self) -> np.ndarray:
        """[tau_R, tau_L, tau_1, tau_2, tau_3] that the devices produce at this instant."""
        tau = np.empty(5)
        tau[0], tau[1] = [b.wheel_torque_nm for b in self.boards]
        qd = self.plant.theta_dot
        for i, a in enumerate(self.actuators):
            tau[2 + i] = a.joint_torque(qd[2 + i])
        return tau

    def step(self, dt: float) -> None:
        """Integrate dt seconds of physics with the devices' torques held, then sense."""
        if self.delays.none:
            self._load_torques()
            self.plant.advance(dt, self.torque)
            self._finish_step(dt)
            return
        self._delayed_step(dt)

    def _delayed_step(self, dt: float) -> None:
        """Lock-step with a real-time loop's delays: the torque set in this cycle acts from
        `write_s` into the period (the last one's until then), and the state the host reads
        at the next tick is sampled `read_s` (the servos) or `wheel_read_s` (the boards)
        before it. The same delays every cycle: a deterministic replay of a real-time run."""
        p, d = self.plant, self.delays
        old_torque, old_holding = self.torque.copy(), p.holding.copy()
        self._load_torques()
        new_torque, new_holding = self.torque.copy(), p.holding.copy()
        events = sorted([(d.write_s, 0), (dt - d.read_s, 1), (dt - d.wheels_s, 2)])
        self.torque[:], p.holding[:] = old_torque, old_holding
        f_sum, t = np.zeros(N), 0.0
        for at, what in events:
            f_sum += self._advance_part(at - t)
            t = at
            if what == 0:
                self.torque[:], p.holding[:] = new_torque, new_holding
            elif what == 1:
                self.sense_servos()
            else:
                self.sense_wheels()
        f_sum += self._advance_part(dt - t)
        p.total_disturbance[:] = f_sum / dt  # over the whole period, as an undelayed step reports it
        self.t += dt
        for hook in self.on_step:
            hook(self.t)
        if self.truth is not None:
            self.truth(self.t, p.y, self.torque, p.total_disturbance)

    def _advance_part(self, dt: float) -> np.ndarray:
        """Advance part of a period with the torque as it stands; f times its duration."""
        if dt <= 0.0:
            return np.zeros(N)
        self.plant.advance(dt, self.torque)
        return self.plant.total_disturbance * dt

    def _load_torques(self) -> None:
        self.torque = self.applied_torque()
        arm, wheel = self.cfg.actuators.arm.unpowered_holding_nm, self.cfg.actuators.wheel.unpowered_holding_nm
        h = self.plant.holding
        h[0], h[1] = [0.0 if b.enabled else wheel for b in self.boards]
        for i, a in enumerate(self.actuators):
            h[2 + i] = 0.0 if a.powered else arm

    def _finish_step(self, dt: float) -> None:
        self.t += dt
        for hook in self.on_step:
            hook(self.t)
        self.sense()
        if self.truth is not None:
            p = self.plant
            self.truth(self.t, p.y, self.torque, p.total_disturbance)

    def fault_time(self) -> float:
        """The clock fault windows count on: seconds since the first control cycle (the
        first group write of setpoints), 0 before it. In lock-step that is robot time; in
        real time the emulator runs for seconds while the host starts and sets up, and a
        `from=4` meant from that moment would fire during configure."""
        origin = self.control_origin
        if origin is None and self.shared_origin is not None and not math.isnan(self.shared_origin[0]):
            origin = self.shared_origin[0]
        return 0.0 if origin is None else self.t - origin

    def note_traffic(self) -> None:
        """After each packet: the first group write of setpoints starts the fault clock."""
        if self.control_origin is None and any(d.goal_writes for d in self.servos):
            self.control_origin = self.t
            if self.shared_origin is not None:
                self.shared_origin[0] = self.t
            if self.stall is not None and self.physics is not None:
                at, seconds = self.stall
                self.physics.stall(self.control_origin + at, seconds)

    def sense(self) -> None:
        self.sense_servos()
        self.sense_wheels()

    def sense_servos(self) -> None:
        y = self.plant.y
        with self.dynamixel.lock:
            for i, a in enumerate(self.actuators):
                a.sense(y[2 + i], y[N + 2 + i], self.torque[2 + i])

    def _note_latest(self) -> None:
        """The snapshot the buses sample from, replaced whole (y copied: the plant rewrites
        its state in place)."""
        self._latest = (self.t, self.plant.y.copy(), self.torque)

    def _sample(self, now: float) -> tuple[np.ndarray, float, np.ndarray]:
        """Real time: the robot at `now` (time.monotonic()), when a request reached a
        device, as a board latching its counter on SYNC does; not at the physics' last
        frame, up to a frame earlier (at 12 rad/s a wheel turns 6 mrad in 0.5 ms, the mean
        age of a frame, which the host would not know of). Returns (state, age, torques)."""
        t, y, torque = self._latest  # one frame's, whichever thread took it in
        origin = self.physics.origin if self.physics is not None else math.nan
        age = min(max(now - origin - t, 0.0), MAX_SAMPLE_EXTRAPOLATION_S) if math.isfinite(origin) else 0.0
        return y, age, torque

    def sample_servos(self, now: float) -> None:
        """The servos sample at `now`: the Dynamixel bus calls this before a packet that
        reads them, holding its lock (so it takes no lock of the robot's: see _latest)."""
        y, age, torque = self._sample(now)
        for i, a in enumerate(self.actuators):
            a.sense(y[2 + i] + age * y[N + 2 + i], y[N + 2 + i], torque[2 + i])

    def sample_wheels(self, now: float) -> None:
        """The boards sample at `now`, when a packet reaches them (a SYNC latches them)."""
        y, age, _ = self._sample(now)
        for k, b in enumerate(self.boards):
            b.set_wheel_state(y[k] + age * y[N + k], y[N + k])

    def sense_wheels(self) -> None:
        y = self.plant.y
        for k, b in enumerate(self.boards):
            b.set_wheel_state(y[k], y[N + k])

    def start_clock(self, fifo_priority: int | None = None) -> None:
        """Real time: start the physics process; robot time 0 is when it is up."""
        self.prepare_clock(fifo_priority).start()

    def prepare_clock(self, fifo_priority: int | None = None) -> PhysicsProcess:
        """Real time: the physics process, made but not started (its shared blocks exist,
        for another process to be given them first)."""
        truth_path = None
        if self.truth is not None:  # the physics writes the rows from here on
            self.truth.close()
            truth_path = self.truth.path
        with self.lock:
            self._load_torques()
            self._note_latest()
            self.physics = PhysicsProcess(PhysicsSpec(self.cfg, self.scenario, self.plant.y.copy(),
                                                      REALTIME_FRAME_S, truth_path, fifo_priority=fifo_priority))
            self.physics.command(self.torque, self.plant.holding)
        return self.physics

    def stop_clock(self) -> None:
        if self.physics is not None:
            self.physics.stop()
            with self.lock:
                self.take_frame()  # the state it stopped in

    def take_frame(self) -> None:
        """Real time: take in the physics' latest frame, if there is a new one."""
        if self.physics is None or not self.physics.read(self._frame):
            return
        if float(self._frame[0]) == self.t:
            return
        p = self.plant
        self.t = t = p.load_frame(self._frame)
        self._note_latest()
        for hook in self.on_step:
            hook(t)
        self.sense_wheels()

    def publish_torques(self) -> None:
        """Real time: tell the physics the torques the devices produce now. Nothing to tell
        when none of what they follow from has moved since the last time: the physics
        holds the command until the next one."""
        if self.physics is None:
            return
        inputs = self._torque_inputs()
        if inputs == self._published_inputs:
            return
        self._load_torques()
        self._note_latest()
        self.physics.command(self.torque, self.plant.holding)
        self._published_inputs = inputs

    def _torque_inputs(self) -> tuple:
        """All that the torques and the holding friction follow from: the frame (its joint
        velocities), the servos' writable registers, and each board's drive."""
        return (self.t, [d.settings_version for d in self.servos],
                [(b.enabled, b.setpoint_ma) for b in self.boards])

    def _setpoint_marks(self) -> tuple[int, ...]:
        return tuple(d.goal_writes for d in self.servos) + tuple(b.setpoints_received for b in self.boards)

    def _complete(self, bus: str) -> bool:
        """Whether every device of `bus` has its setpoint for the current cycle. A servo
        that is off the bus (a `silent` fault) cannot get one, so it is not waited for."""
        marks = self._setpoint_marks()
        n = len(self.servos)
        if bus == "dynamixel":
            on_bus = [d in self.dynamixel.devices for d in self.servos]
            return all(m > c or not here for m, c, here in zip(marks[:n], self._cycle_marks[:n], on_bus))
        return all(m > c for m, c in zip(marks[n:], self._cycle_marks[n:]))

    def wait_for_cycle(self, bus: str) -> bool:
        """Lock-step: hold `bus`'s next traffic until the other bus completes the cycle.
        Returns whether it waited. A bus waits out LOCKSTEP_WAIT_S once per cycle at most."""
        other = "can" if bus == "dynamixel" else "dynamixel"
        if bus in self._gave_up or not (self._complete(bus) and not self._complete(other)):
            return False
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        while self._complete(bus) and not self._complete(other):
            left = deadline - time.monotonic()
            if left <= 0:
                self._gave_up.add(bus)
                break
            self._cycle_done.wait(left)
        return True

    def after_traffic(self) -> None:
        """Lock-step: one period per cycle, once every device has its setpoint."""
        if self._complete("dynamixel") and self._complete("can"):
            self._cycle_marks = self._setpoint_marks()
            self._gave_up.clear()
            self.step(self.period_s)
            self.cycles += 1
            self._cycle_done.notify_all()

    def torque_states(self) -> dict[str, bool]:
        """Which motors could produce torque now, as seen from the devices' side."""
        states = {f"servo_{d.id}": d.torque_enabled for d in self.servos}
        states.update({f"wheel_{b.config.node}": b.enabled for b in self.boards})
        return states


class _Coupled:
    """An endpoint that shares the robot's lock with the physics, and whose traffic may
    complete a lock-step cycle."""

    def __init__(self, robot: EmulatedRobot, inner, bus: str):
        self.robot, self.inner, self.bus = robot, inner, bus
        self._bus_lock = threading.Lock()  # this bus's devices: one packet or tick at a time

    def receive(self, data: bytes, now: float) -> Output:
        if not self.robot.lockstep:
            return self._receive_realtime(data, now)
        with self.robot.lock:
            # Lock-step: byte by byte, so that a packet that came in the same chunk as this
            # bus's last setpoint of a cycle waits for the cycle as a later one would.
            out = []
            for k in range(len(data)):
                if self.robot.wait_for_cycle(self.bus):
                    now = max(now, time.monotonic())  # the wait took time: replies go out from now
                out += self.inner.receive(data[k:k + 1], now)
                self.robot.note_traffic()
                self.robot.after_traffic()
            return out

    def _receive_realtime(self, data: bytes, now: float) -> Output:
        """The robot's lock around what both buses share (the frame taken in, the torques
        told to the physics), not around the packet's own handling: two buses are two
        wires, and a servo's reply must not wait for the wheel boards' frames."""
        with self.robot.lock:
            self.robot.take_frame()
            if self.bus == "can":
                self.robot.sample_wheels(now)
        with self._bus_lock:  # the servos are sampled by their bus, for the packets that read them
            out = self.inner.receive(data, now)
        with self.robot.lock:
            self.robot.note_traffic()
            self.robot.publish_torques()
        return out

    def tick(self, now: float) -> Output:
        if self.robot.lockstep:
            with self.robot.lock:
                return self.inner.tick(now)
        with self.robot.lock:
            self.robot.take_frame()
        with self._bus_lock:
            out = self.inner.tick(now)
        with self.robot.lock:
            self.robot.publish_torques()
        return out
