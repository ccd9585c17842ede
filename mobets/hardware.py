"""RobotHardware: the arm's MX-64s and the wheel boards behind one lifecycle.

configure opens both links and sets every device up with torque off; activate reads the
state and enables torque; read and write run each cycle and never sleep (the wheels'
replies are awaited at most `wheel_wait_s`); deactivate zeroes the torques and turns
every motor off, trying each even when another fails.

The two buses are two wires, run side by side: each read sends the wheels' SYNC, then the
arm's Sync Read, and takes in the boards' replies as they come between the servos'
statuses (Mx64Arm.read's `between`); what is still missing is waited for after. So the
wheels are sampled with the arm, not a period before (a SYNC pipelined at the previous
write made their state a period old, and their control chattered). The SYNC goes first:
the emulator serves both buses under one GIL and stamps a packet when it gets to it, and
a SYNC handled after the Sync Read latched the boards ~0.5 ms later than the host's stamp
(the wheels turn 6 mrad in that time at 12 rad/s; tracking after convergence went from
0.20 to 0.28 mm at 250 Hz). Each value's sample time is in Measurement.sampled_at.
"""

from __future__ import annotations

import math
import time

import can
import numpy as np

from mobets import log
from mobets.core.config import ConfigError, MobetsConfig
from mobets.drivers.dynamixel.mx64 import Mx64Arm
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.state import Lifecycle
from mobets.drivers.dynamixel.tables import model_name
from mobets.drivers.dynamixel.timing import PacketTiming
from mobets.drivers.wheels.can_io import open_can_bus
from mobets.drivers.wheels.client import BusSettings, WheelBoards
from mobets.drivers.wheels.errors import BOARD_FAULT_FIX, BoardFault, describe_faults
from mobets.drivers.wheels.frames import Fault
from mobets.loop.hardware import Measurement

RETURN_DELAY_S = 0.0  # configure sets Return Delay Time 0
ACTIVATE_WAIT_S, ACTIVATE_TRIES = 0.1, 20  # the first state's wait for the wheel boards, and its tries (a lossy link)
LOCKSTEP_PATIENCE_S = 0.25  # lock-step: how long a reply or a write may take (no deadline to keep)
# Lock-step: how long the boards' replies may trail the servos' statuses. The emulator
# answers a cycle's Sync Read only after the boards have answered its SYNC, so they are on
# their way by then; the wait covers replies a fault delays (10 ms, and a loaded machine's
# stall on top: at 20 ms a CI run once lost one, and lock-step its repeatability), and is
# all that a reply a fault dropped costs (the whole patience made 5 % lost replies a crawl).
LOCKSTEP_WHEEL_GRACE_S = 0.05
# Setting up and shutting down keep no deadline either: a reply held up past a cycle's
# margin would time out, then arrive late and be taken for the next transaction's.
SETUP_MARGIN_S = 0.05
LOCKSTEP_BUS_WATCHDOG_S = 2.54  # the servo's longest (127 x 20 ms)


class HardwareStateError(RuntimeError):
    """A lifecycle step out of order (a read before configure, a write before activate)."""


class RobotHardware:
    """The lifecycle is ros2_control's: UNCONFIGURED -configure-> INACTIVE -activate->
    ACTIVE -deactivate-> INACTIVE, and close() -> FINALIZED from anywhere. Each step says
    which states it needs; deactivate and close run from any, so every way out turns the
    motors off."""

    def __init__(self, cfg: MobetsConfig, dynamixel_url: str, can_interface: str, can_channel: str, *,
                 rate_hz: float, lockstep: bool = False, delays_s: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.cfg = cfg
        self.dynamixel_url, self.can_interface, self.can_channel = dynamixel_url, can_interface, can_channel
        period = 1.0 / rate_hz
        # Lock-step has no deadline, only an emulator that may be slower than the wire.
        self.wheel_wait_s = LOCKSTEP_WHEEL_GRACE_S if lockstep else max(0.9 * period, 0.001)
        self.lockstep = lockstep
        # The boards' watchdog guards a real robot in real time; a lock-step emulator may
        # stall for longer than a period without anything being wrong.
        self.watchdog_s = 1.0 if lockstep else max(0.05, 10 * period)
        self.port: TransportPortHandler | None = None
        self.arm: Mx64Arm | None = None
        self.can_bus: can.BusABC | None = None
        self.wheels: WheelBoards | None = None
        self.m = Measurement()
        # How long a wheel's state may be carried forward while its replies are late (real
        # time) or lost (a lossy link, in either mode). The wheels move slowly next to this
        # (15 rad/s at most: 0.3 rad in 20 ms). Lock-step counts it in robot time.
        self.wheel_hold_s = max(0.02, 10 * period)
        self._wheel_seen = [float("-inf"), float("-inf")]
        self.wheel_late = 0
        self._synced_at = 0.0
        # The servos latch when the Sync Read's last byte reaches them (RDT 0): 17 bytes on P2
        self._sync_read_wire_s = 17 * 10 / cfg.dynamixel.baud
        # Lock-step playing a real-time loop's delays: the emulator samples the servos and
        # the boards this long before each tick (firmware_mock.robot.Delays).
        self._lockstep_age = (delays_s[0], delays_s[2])
        self.state = Lifecycle.UNCONFIGURED

    def _require(self, step: str, *allowed: Lifecycle) -> None:
        if self.state not in allowed:
            raise HardwareStateError(f"RobotHardware.{step}() needs it {' or '.join(s.value for s in allowed)}, "
                                     f"but it is {self.state.value}")

    # -- lifecycle -------------------------------------------------------------------------
    def configure(self) -> list[str]:
        self._require("configure", Lifecycle.UNCONFIGURED)
        bus = self.cfg.dynamixel
        # Lock-step: the servos' replies wait for the emulator's physics step, which on a
        # loaded host can take longer than a reply's 3 ms margin; a timed-out read retried
        # there leaves a late status behind, and the run stops being repeatable.
        margin = {"margin_s": LOCKSTEP_PATIENCE_S} if self.lockstep else {}
        self._cycle_timing = PacketTiming(return_delay_s=RETURN_DELAY_S, **margin)
        self._setup_timing = PacketTiming(return_delay_s=RETURN_DELAY_S,
                                          margin_s=max(SETUP_MARGIN_S, self._cycle_timing.margin_s))
        self.port = TransportPortHandler.from_url(self.dynamixel_url, bus.baud, float(bus.protocol),
                                                  self._setup_timing)
        if not self.port.openPort():
            raise ConfigError(f"{self.dynamixel_url}: could not open the servos' port")
        notes = list(self.port.transport.warnings)
        self.arm = Mx64Arm(self.port, bus, self.cfg.actuators.arm, bus_watchdog_s=self._bus_watchdog_s())
        self.arm.configure()
        if self.arm.watchdog_cleared:
            notes.append(f"servo(s) {', '.join(map(str, self.arm.watchdog_cleared))}: the bus watchdog had "
                         "stopped them (the last session stopped talking with torque on); cleared")
        try:
            self.can_bus = open_can_bus(self.can_interface, self.can_channel, self.cfg.can.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise ConfigError(f"--can {self.can_interface}:{self.can_channel}: could not open the wheel boards' "
                              f"bus ({e}); check the interface name and the device") from None
        right, left = self.cfg.can.nodes
        # pyserial (slcan) fails a write that merely took longer than the send timeout.
        send = {"send_timeout_s": LOCKSTEP_PATIENCE_S} if self.lockstep else {}
        self.wheels = WheelBoards(self.can_bus, self.cfg.actuators.wheel, BusSettings(right_node=right, left_node=left,
                                                                             watchdog_s=self.watchdog_s, **send))
        beats = self.wheels.configure()
        notes += self._clear_stale_watchdog(beats)
        self._beats = dict(beats)
        self.state = Lifecycle.INACTIVE
        return notes

    def found(self) -> dict:
        """What configure found, for metrics.json's `robot` (and `mobets check`'s reader)."""
        bus = self.cfg.dynamixel
        return {"port": self.dynamixel_url, "baud": bus.baud, "protocol": bus.protocol,
                "can": f"{self.can_interface}:{self.can_channel}",
                "servos": [{"id": i.servo_id, "joint": i.joint, "model_number": i.model_number,
                            "model_name": model_name(i.model_number), "firmware": i.firmware_version}
                           for i in self.arm.servos.values()],
                "wheel_boards": [{"side": side, "node": b.node, "state": b.state.name.lower(),
                                  "faults": b.faults.name if b.faults else None, "protocol_version": b.protocol_version}
                                 for side, b in self._beats.items()]}

    def found_line(self) -> str:
        """found() in one line, said at the start of a run."""
        f = self.found()
        servos = f["servos"]
        models = sorted({f"{s['model_name']} firmware {s['firmware']}" for s in servos})
        boards = ", ".join(f"{b['side']} (node {b['node']})" for b in f["wheel_boards"])
        return (f"robot: servos {', '.join(str(s['id']) for s in servos)} ({'; '.join(models)}) at {f['baud']} bps "
                f"on {f['port']}; wheel boards {boards}, protocol "
                f"{', '.join(sorted({str(b['protocol_version']) for b in f['wheel_boards']}))} on {f['can']}")

    def _bus_watchdog_s(self) -> float:
        """The servos' own watchdog: the configured one in real time. Lock-step waits on the
        emulator's physics, which on a loaded host may hold a cycle for a second or more,
        so it takes the longest the servo has (2.54 s), as the boards take 1 s there."""
        configured = self.cfg.dynamixel.bus_watchdog_ms / 1000.0
        return max(configured, LOCKSTEP_BUS_WATCHDOG_S) if self.lockstep and configured > 0 else configured

    def _clear_stale_watchdog(self, beats) -> list[str]:
        """A board whose only latched fault is its watchdog tripped when the last session
        stopped sending (the usual end of a run): clear it and say so. Any other latched
        fault is the robot's, for a person to look at."""
        latched = {side: beat.faults for side, beat in beats.items() if beat.faults}
        serious = {side: fault for side, fault in latched.items() if fault & ~Fault.WATCHDOG}
        if serious:
            raise ConfigError(f"wheel board fault latched before the run: {describe_faults(serious)}; "
                              f"fix: {BOARD_FAULT_FIX}")
        if not latched:
            return []
        self.wheels.clear_faults()
        return [f"{' and '.join(sorted(latched))} wheel board(s): cleared the watchdog fault latched when the "
                "last session stopped sending setpoints"]

    def activate(self) -> Measurement:
        self._require("activate", Lifecycle.INACTIVE)
        # No deadline yet: the first state may take longer than a cycle's wait (a reply held
        # up for a few ms must not stop the run before it starts), so wait longer, and ask
        # again a few times; each read is a new SYNC and a new group read.
        wait, self.wheel_wait_s = self.wheel_wait_s, max(self.wheel_wait_s, ACTIVATE_WAIT_S)
        try:
            for _ in range(ACTIVATE_TRIES):
                m = self.read(0.0, 0.0)
                if m.ok:
                    break
        finally:
            self.wheel_wait_s = wait
        if m.ok:
            self.arm.activate()
            self.wheels.enable()
            self.port.timing = self._cycle_timing  # from here on, each cycle keeps its deadline
            self.state = Lifecycle.ACTIVE
        return m

    def read(self, t: float, dt: float) -> Measurement:
        if self.state is not Lifecycle.ACTIVE:  # activate reads while INACTIVE
            self._require("read", Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        m = self.m
        self._send_sync(t)  # before the arm's Sync Read: the boards answer while it runs
        asked = t if self.lockstep else time.monotonic()
        # Two buses, two wires: the wheels' frames are taken in while the servos' replies
        # are on theirs; the read after the arm's waits only for the rest.
        arm = self.arm.read(between=self.wheels.take_arrived)
        wheels = self.wheels.read(self.wheel_wait_s)
        m.theta[2:] = arm.positions_rad
        m.theta_dot[2:] = arm.velocities_rad_s
        m.sampled_at[2:] = asked - self._lockstep_age[0] if self.lockstep else asked + self._sync_read_wire_s
        problems = []
        if arm.failed:
            problems.append(f"servo(s) {', '.join(map(str, arm.failed))} did not answer")
        now = t if self.lockstep else time.monotonic()
        for k, side in enumerate(("right", "left")):
            w = wheels.states.get(side)
            if w is not None:
                m.theta[k], m.theta_dot[k] = w.angle_rad, w.velocity_rad_s
                # real time: when the board latched it, from its own clock (the SYNC left the
                # host up to a millisecond before it got there); lock-step: the tick's
                m.sampled_at[k] = self._synced_at if self.lockstep else w.latched_at
                self._wheel_seen[k] = now
            elif now - self._wheel_seen[k] <= self.wheel_hold_s:
                # Late or lost, for a few periods: the wheel's last state stands in, with
                # the time it was taken, and the loop moves it on to the present at its
                # velocity.
                self.wheel_late += 1
            else:
                problems.append(f"{side} wheel board did not answer")
        if wheels.confirmed_faults:  # the board switched its motor off: no held state brings it back
            raise BoardFault(wheels.confirmed_faults)
        m.ok = not problems and bool(np.all(np.isfinite(m.theta)))
        m.error = "; ".join(problems)
        return m

    def write(self, t: float, dt: float, tau: np.ndarray) -> None:
        if self.state is not Lifecycle.ACTIVE:
            self._require("write", Lifecycle.ACTIVE)
        # The wheels first: the emulator (or an adapter) handles their frames while the
        # arm's Sync Write is on the wire, rather than when the next Sync Read arrives.
        self.wheels.write_torque(float(tau[0]), float(tau[1]))
        self.arm.write(tau[2:])

    def _send_sync(self, t: float) -> None:
        """The boards latch their encoders when the SYNC reaches them: that is the wheels' sample time."""
        self.wheels.sync()
        self._synced_at = t - self._lockstep_age[1] if self.lockstep else time.monotonic()

    def deactivate(self) -> list[str]:
        errors: list[str] = []
        if self.port is not None:
            self.port.timing = self._setup_timing
        if self.wheels is not None:
            for action in (lambda: self.wheels.write_torque(0.0, 0.0), self.wheels.disable):
                try:
                    action()
                except Exception as e:  # noqa: BLE001 - every motor gets its chance to go off
                    errors.append(f"wheel boards: {type(e).__name__}: {e}")
        if self.arm is not None:
            try:
                self.arm.deactivate()
            except Exception as e:  # noqa: BLE001
                errors.append(f"arm: {type(e).__name__}: {e}")
        if self.state is Lifecycle.ACTIVE:
            self.state = Lifecycle.INACTIVE
        return errors

    def close(self) -> None:
        """Closes the ports; an active robot is deactivated first (every motor off), so a
        caller that only closes (the lab's jog and bench did) does not leave the wheel
        boards driving until their 50 ms watchdog."""
        if self.state is Lifecycle.ACTIVE:
            for error in self.deactivate():
                log.get().warning(f"closing: {error}")
        if self.arm is not None:
            try:
                self.arm.close()
            except Exception:  # noqa: BLE001 - closing must not mask the run's outcome
                pass
        if self.can_bus is not None:
            try:
                self.can_bus.shutdown()  # its close command: a dead link fails it, and that is no news
            except (can.CanError, OSError):
                pass
        self.state = Lifecycle.FINALIZED

    def counters(self) -> dict:
        arm = self.arm.counters if self.arm is not None else {}
        wheels = vars(self.wheels.counters) if self.wheels is not None and hasattr(self.wheels, "counters") else {}
        return {
            "transactions": arm.get("transactions", 0),
            "retries": arm.get("retries", 0),
            "timeouts": arm.get("timeouts", 0) + int(wheels.get("timeouts", 0) or 0),
            "crc_errors": arm.get("crc_errors", 0),
            "wheel_replies_late": self.wheel_late,
            "arm": arm,
            "wheels": {**{k: v for k, v in wheels.items() if isinstance(v, (int, float)) and math.isfinite(v)},
                       "garbled_lines": getattr(self.can_bus, "garbled_lines", 0),  # slcan lines a noisy link broke
                       "writes_deferred": getattr(self.can_bus, "writes_deferred", 0)},  # the adapter's buffer full
        }
