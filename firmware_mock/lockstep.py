"""Lock-step clocking: the plant advances exactly one control period once every bus has
its setpoints for the cycle (a Goal Current or Goal Torque in a Sync Write to each servo,
and a setpoint to each wheel board). Nothing else moves it, so a run is repeatable.

A bus whose setpoints are in waits, before it serves more traffic, for the other bus to
finish the cycle: the two ptys are served on two threads, and the host's next read on one
must not overtake its last write on the other. With `Delays`, each cycle replays a
real-time loop's delays (the state read a little before the tick, the torque acting a
little after it), the same every cycle.

A read of the servos waits until the boards' side has handled every byte the host wrote
to it before (a second at most): a host that sends the wheels' SYNC before the arm's Sync
Read, as RobotHardware does, then holds the servos' statuses only once the boards' replies
are on their way, so it need wait only briefly for them, and a reply that a fault dropped
costs that brief wait rather than the whole patience a slow emulator is given.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from mobets.core.plant import N
from mobets.firmware_mock.delays import Delays
from mobets.firmware_mock.pty_link import Output
from mobets.firmware_mock.robot import Coupled, EmulatedRobot

LOCKSTEP_WAIT_S = 1.0  # past this a bus stops waiting for the other (a host using only one)
BOARDS_POLL_S = 0.0002  # a servos' read waiting for the boards' side looks this often
# ... for their replies due this soon: lock-step times no wire, so at once, or a short
# delay fault's (a longer one's are not waited for)
BOARDS_DUE_S = 0.002


class LockstepClock:
    lockstep = True
    physics = None  # no physics process: the plant steps here

    def __init__(self, robot: EmulatedRobot, period_s: float, delays: Delays = Delays()):
        self.robot, self.period_s, self.delays = robot, period_s, delays
        self._cycle_done = threading.Condition(robot.lock)
        self._cycle_marks = self._setpoint_marks()
        self._completion_key: tuple | None = None
        self._completion_value: dict[str, bool] = {}
        self._gave_up: set[str] = set()  # buses that waited LOCKSTEP_WAIT_S this cycle
        # The boards' link: whether bytes the host wrote to it are still to be handled
        # (PtyLink.input_pending); None when nothing else serves it (one thread, null modems).
        self.boards_input_pending: Callable[[float], bool] | None = None
        robot.dynamixel.sample = self._await_boards  # before a read instruction runs
        self.cycles = 0

    # -- a bus's traffic ---------------------------------------------------------------------
    def receive(self, endpoint: Coupled, data: bytes, now: float) -> Output:
        """Packet by packet, under the robot's lock: a packet that came in the same chunk as
        this bus's last setpoint of a cycle waits for the cycle as a later one would. Only
        a packet that runs can complete a bus's cycle, so this is the result of feeding a
        byte at a time (as lock-step once did, at ~10 µs of Python a byte)."""
        robot = self.robot
        with robot.lock:
            out = []
            k = 0
            while k < len(data):
                if self.wait_for_cycle(endpoint.bus):
                    now = max(now, time.monotonic())  # the wait took time: replies go out from now
                used, replies = endpoint.inner.receive_packet(data[k:], now)
                out += replies
                k += used
                robot.note_traffic()
                self.after_traffic()
            return out

    def tick(self, endpoint: Coupled, now: float) -> Output:
        with self.robot.lock:
            return endpoint.inner.tick(now)

    def on_control_origin(self, origin: float) -> None:
        """Nothing to start: lock-step has no clock to fall behind."""

    def stop(self) -> None:
        """Nothing runs on its own."""

    # -- the cycle -----------------------------------------------------------------------------
    def _setpoint_marks(self) -> tuple[int, ...]:
        r = self.robot
        return tuple([d.goal_writes for d in r.servos] + [b.setpoints_sent for b in r.boards])

    def _completion(self) -> dict[str, bool]:
        """Whether each bus has every setpoint of the current cycle. Asked after every byte
        (several times), it is worked out again only when a setpoint came or a servo left
        or rejoined the bus: building it each time was most of lock-step's cost per byte."""
        key = (self._setpoint_marks(), len(self.robot.dynamixel.devices))
        if key != self._completion_key:
            self._completion_key = key
            self._completion_value = {bus: self._complete(bus, key[0]) for bus in ("dynamixel", "can")}
        return self._completion_value

    def _complete(self, bus: str, marks: tuple[int, ...]) -> bool:
        """Whether every device of `bus` has its setpoint for the current cycle. A servo
        that is off the bus (a `silent` fault) cannot get one, so it is not waited for; a
        board's counts once the host sent it, heard or not."""
        r = self.robot
        n = len(r.servos)
        if bus == "dynamixel":
            on_bus = [d in r.dynamixel.devices for d in r.servos]
            return all(m > c or not here for m, c, here in zip(marks[:n], self._cycle_marks[:n], on_bus))
        return all(m > c for m, c in zip(marks[n:], self._cycle_marks[n:]))  # boards: setpoints sent to them

    def wait_for_cycle(self, bus: str) -> bool:
        """Hold `bus`'s next traffic until the other bus completes the cycle. Returns
        whether it waited. A bus waits out LOCKSTEP_WAIT_S once per cycle at most."""
        other = "can" if bus == "dynamixel" else "dynamixel"
        if bus in self._gave_up or not self._held(bus, other):
            return False
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        while self._held(bus, other):
            left = deadline - time.monotonic()
            if left <= 0:
                self._gave_up.add(bus)
                break
            self._cycle_done.wait(left)
        return True

    def _held(self, bus: str, other: str) -> bool:
        done = self._completion()
        return done[bus] and not done[other]

    def _await_boards(self, now: float) -> None:
        """A read of the servos runs once the boards' side has handled what the host wrote
        to it before, and written the replies due within BOARDS_DUE_S; polled (the boards'
        link writes them after the lock is released), for LOCKSTEP_WAIT_S at most, once
        per cycle."""
        pending = self.boards_input_pending
        if pending is None or "boards" in self._gave_up or not pending(BOARDS_DUE_S):
            return
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        while pending(BOARDS_DUE_S):
            if time.monotonic() >= deadline:
                self._gave_up.add("boards")
                return
            self._cycle_done.wait(BOARDS_POLL_S)

    def after_traffic(self) -> None:
        """One period per cycle, once every device has its setpoint."""
        done = self._completion()
        if done["dynamixel"] and done["can"]:
            self._cycle_marks = self._setpoint_marks()
            self._completion_key = None  # a new cycle: nothing is complete
            self._gave_up.clear()
            self.step(self.period_s)
            self.cycles += 1
            self._cycle_done.notify_all()

    # -- the physics ------------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Integrate dt seconds of physics with the devices' torques held, then sense."""
        robot = self.robot
        if self.delays.none:
            robot.load_torques()
            robot.plant.advance(dt, robot.torque)
            robot.finish_step(dt)
            robot.sense()
            return
        self._delayed_step(dt)

    def _delayed_step(self, dt: float) -> None:
        """The torque set in this cycle acts from `write_s` into the period (the last one's
        until then), and the state the host reads at the next tick is sampled `read_s` (the
        servos) or `wheel_read_s` (the boards) before it."""
        robot, d = self.robot, self.delays
        p = robot.plant
        old_torque, old_holding = robot.torque.copy(), p.holding.copy()
        robot.load_torques()
        new_torque, new_holding = robot.torque.copy(), p.holding.copy()
        events = sorted([(d.write_s, 0), (dt - d.read_s, 1), (dt - d.wheels_s, 2)])
        robot.torque[:], p.holding[:] = old_torque, old_holding
        f_sum, t = np.zeros(N), 0.0
        for at, what in events:
            f_sum += self._advance_part(at - t)
            t = at
            if what == 0:
                robot.torque[:], p.holding[:] = new_torque, new_holding
            elif what == 1:
                robot.sense_servos()
            else:
                robot.sense_wheels()
        f_sum += self._advance_part(dt - t)
        p.total_disturbance[:] = f_sum / dt  # over the whole period, as an undelayed step reports it
        robot.finish_step(dt)

    def _advance_part(self, dt: float) -> np.ndarray:
        """Advance part of a period with the torque as it stands; f times its duration."""
        if dt <= 0.0:
            return np.zeros(N)
        plant = self.robot.plant
        plant.advance(dt, self.robot.torque)
        return plant.total_disturbance * dt


def lockstep(period_s: float, delays: Delays = Delays()) -> Callable[[EmulatedRobot], LockstepClock]:
    """The clocking an EmulatedRobot is built with: one period of `period_s` per cycle."""
    return lambda robot: LockstepClock(robot, period_s, delays)
