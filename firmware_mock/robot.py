"""The emulated robot: the true robot's physics behind three MX-64s and two wheel boards.

Both buses are endpoints a PtyLink serves, each on its own thread; one lock makes each
call (a host packet arriving, a timer tick) see the devices and the physics together. In
real time the Emulator serves the wheel boards from a process of their own
(wheels_process.py, with an EmulatedRobot of its own for their side): two wires, no GIL
between them.

The robot composes the devices and the plant; how the physics advances is its clock, one
of two strategies it is built with:
- `RealtimeClock` (realtime.py): the physics runs in a process of its own on the
  monotonic clock, and the devices sample its latest frame when a request reaches them;
- `LockstepClock` (lockstep.py): the plant advances by exactly one control period once
  every bus has its setpoints for the cycle, so that a run is repeatable.

Ground truth (the true state, torques and the total disturbance f) goes to a side
channel, never into the protocol.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Protocol

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.plant import N, Plant
from mobets.firmware_mock.actuators import Mount, Mx64Actuator
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.pty_link import Output
from mobets.firmware_mock.servo_variants import ServoVariant
from mobets.firmware_mock.truth import TruthFile
from mobets.firmware_mock.wheels import BoardConfig, SlcanAdapter, WheelBoard

GOAL_ADDRESS = {2: 102, 1: 71}  # Goal Current (P2), Goal Torque (P1)


class Clock(Protocol):
    """How the robot's physics advances, and how a bus's traffic meets it."""

    lockstep: bool
    cycles: int  # control cycles stepped (lock-step; 0 in real time)
    physics: object | None  # real time: the physics process's handle

    def receive(self, endpoint: Coupled, data: bytes, now: float) -> Output: ...
    def tick(self, endpoint: Coupled, now: float) -> Output: ...
    def on_control_origin(self, origin: float) -> None: ...
    def stop(self) -> None: ...


def _baud(variant: ServoVariant | None, default: int) -> int:
    return variant.baud if variant is not None and variant.baud is not None else default


def _vary(servo: Mx64, variant: ServoVariant | None) -> Mx64:
    if variant is not None:
        servo.set_identity(variant.model, variant.firmware)
        if variant.voltage_v is not None:
            servo.supply_dv = round(10 * variant.voltage_v)
    return servo


def _at_rest(servo: Mx64) -> Mx64:
    servo.set_present(2048, 0, 0, servo.supply_dv, 30)
    return servo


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


class EmulatedRobot:
    def __init__(self, cfg: MobetsConfig, scenario: ScenarioConfig, clocking: Callable[[EmulatedRobot], Clock], *,
                 truth: TruthFile | None = None, protocol: int | None = None, shared_origin=None,
                 servo_variants: tuple[ServoVariant, ...] = ()):
        self.cfg = cfg
        self.scenario = scenario
        self.truth = truth
        self.lock = threading.RLock()
        self.plant = Plant.at_start(cfg, scenario)

        bus_cfg = cfg.dynamixel
        self.protocol = protocol if protocol is not None else bus_cfg.protocol
        variants = {v.id: v for v in servo_variants}
        self.servos = [_vary(_PhysicalMx64(self.protocol, i, _baud(variants.get(i), bus_cfg.baud)), variants.get(i))
                       for i in bus_cfg.ids]
        self.actuators = [Mx64Actuator(d, cfg.actuators.arm, Mount(z, s))
                          for d, z, s in zip(self.servos, bus_cfg.zero_counts, bus_cfg.directions)]
        # servos on the cable with no joint behind them (--servo with an ID the arm has not)
        self.spares = [_at_rest(_vary(Mx64(self.protocol, v.id, _baud(v, bus_cfg.baud)), v))
                       for v in servo_variants if v.id not in bus_cfg.ids]
        self.dynamixel = _CycleBus(self.protocol, [*self.servos, *self.spares], bus_cfg.baud)
        self.boards = [WheelBoard(BoardConfig.from_actuator(n, cfg.actuators.wheel)) for n in cfg.can.nodes]
        self.can = SlcanAdapter(self.boards, bitrate=cfg.can.bitrate)

        self.t = 0.0  # robot time: seconds of physics integrated so far
        self.on_step: list[Callable[[float], None]] = []  # e.g. device faults due at a time
        self.control_origin: float | None = None  # robot time of the first control cycle
        # Real time with the wheel boards in a process of their own: a shared double (NaN
        # until then) through which the servos' side tells it that time (the fault clock).
        self.shared_origin = shared_origin
        self.torque = np.zeros(5)
        self.clock = clocking(self)
        self.sense()
        if truth is not None:  # the start, so that row k is the state after k periods
            truth(0.0, self.plant.y, self.torque, np.full(5, np.nan))

    @property
    def lockstep(self) -> bool:
        return self.clock.lockstep

    # -- the two endpoints a PtyLink serves ------------------------------------------------
    def dynamixel_endpoint(self) -> Coupled:
        return Coupled(self, self.dynamixel, "dynamixel")

    def can_endpoint(self) -> Coupled:
        return Coupled(self, self.can, "can")

    # -- what the devices do to the plant, and the plant to the devices --------------------
    def applied_torque(self) -> np.ndarray:
        """[tau_R, tau_L, tau_1, tau_2, tau_3] that the devices produce at this instant."""
        tau = np.empty(5)
        tau[0], tau[1] = [b.wheel_torque_nm for b in self.boards]
        qd = self.plant.theta_dot
        for i, a in enumerate(self.actuators):
            tau[2 + i] = a.joint_torque(qd[2 + i])
        return tau

    def load_torques(self) -> None:
        """The torques the devices produce, and the holding friction of the unpowered ones."""
        self.torque = self.applied_torque()
        arm, wheel = self.cfg.actuators.arm.unpowered_holding_nm, self.cfg.actuators.wheel.unpowered_holding_nm
        h = self.plant.holding
        h[0], h[1] = [0.0 if b.enabled else wheel for b in self.boards]
        for i, a in enumerate(self.actuators):
            h[2 + i] = 0.0 if a.powered else arm

    def finish_step(self, dt: float) -> None:
        """After the plant advanced dt: robot time, the faults due, the ground truth."""
        self.t += dt
        for hook in self.on_step:
            hook(self.t)
        if self.truth is not None:
            p = self.plant
            self.truth(self.t, p.y, self.torque, p.total_disturbance)

    def sense(self) -> None:
        self.sense_servos()
        self.sense_wheels()

    def sense_servos(self) -> None:
        y = self.plant.y
        with self.dynamixel.lock:
            for i, a in enumerate(self.actuators):
                a.sense(y[2 + i], y[N + 2 + i], self.torque[2 + i])

    def sense_wheels(self) -> None:
        y = self.plant.y
        for k, b in enumerate(self.boards):
            b.set_wheel_state(y[k], y[N + k])

    # -- the fault clock ------------------------------------------------------------------------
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
            self.clock.on_control_origin(self.t)

    def torque_states(self) -> dict[str, bool]:
        """Which motors could produce torque now, as seen from the devices' side."""
        states = {f"servo_{d.id}": d.torque_enabled for d in self.servos}
        states.update({f"wheel_{b.config.node}": b.enabled for b in self.boards})
        return states


class Coupled:
    """An endpoint that meets the robot's physics through its clock."""

    def __init__(self, robot: EmulatedRobot, inner, bus: str):
        self.robot, self.inner, self.bus = robot, inner, bus
        self.bus_lock = threading.Lock()  # this bus's devices: one packet or tick at a time

    def receive(self, data: bytes, now: float) -> Output:
        return self.robot.clock.receive(self, data, now)

    def tick(self, now: float) -> Output:
        return self.robot.clock.tick(self, now)
