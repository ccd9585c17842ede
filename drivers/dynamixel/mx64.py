"""Mx64Arm: the arm's three MX-64s in current (torque) mode, with a ros2_control lifecycle.

    arm = Mx64Arm(TransportPortHandler.from_url(url, bus.baud, float(bus.protocol)), bus, actuator)
    arm.configure()      # UNCONFIGURED -> INACTIVE: talk to the servos, set them up, torque off
    arm.activate()       # INACTIVE -> ACTIVE: zero goal, torque on (verified)
    state = arm.read()   # every cycle: one group read; never sleeps
    arm.write(torques)   # every cycle: one Sync Write; never sleeps
    arm.deactivate()     # ACTIVE -> INACTIVE: zero goal, torque off on every servo
    arm.close()          # -> FINALIZED

Both firmwares, P2 (model 311: Goal Current, one Sync Read of 10 bytes at 126) and P1
(model 310: Goal Torque, one Bulk Read of 6 bytes at 36), through one strategy object
chosen at construction (.firmware): what differs between them lives there.

Units live in drivers.dynamixel.units, registers in .tables, errors in .errors, and the
retried transactions in .transactions; this module is only the lifecycle and the cycle.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT
from mobets.drivers.dynamixel import units
from mobets.drivers.dynamixel.errors import (
    CommunicationError,
    ConfigurationError,
    DeviceError,
    DynamixelError,
    LifecycleError,
    ServoErrors,
    raise_collected,
)
from mobets.drivers.dynamixel.firmware import firmware_for
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.settings import ServoActuator, ServoBus
from mobets.drivers.dynamixel.state import ArmState, Lifecycle, ServoInfo
from mobets.drivers.dynamixel.tables import MODEL_NUMBER, STATUS_RETURN_ALL, HardwareError, model_name
from mobets.drivers.dynamixel.transactions import Transactions
from mobets.drivers.dynamixel.units import Joint
from mobets.drivers.transport import TransportError

# One missed reply costs a packet timeout (wire time + link latency + return delay + the
# 3 ms default margin, ~4 ms at 1 Mbps): 10 ms allows about two retries and bounds what a
# bad cycle can overrun.
DEFAULT_RETRY_BUDGET_S = 0.010
# Setting up and shutting down keep no deadline: there each transaction is tried until it
# gets through (ROBOTIS' ros2 hardware interface tries torque enable ten times). Five
# retries lose a transaction once in 3e7 at 5 % lost replies, once in 1.6e4 at 20 %.
SETUP_RETRIES = 5
REBOOT_POLL_S = 0.02
BROADCAST_TRIES = 2  # deactivate's last resort, sent twice: it gets no reply to say it was heard

__all__ = ["ArmState", "Lifecycle", "Mx64Arm", "ServoInfo"]


class Mx64Arm:
    def __init__(self, port: TransportPortHandler, bus: ServoBus, actuator: ServoActuator, *,
                 retries: int = 2, retry_budget_s: float = DEFAULT_RETRY_BUDGET_S,
                 gear_ratios: Sequence[float] = (1.0, 1.0, 1.0), reboot_timeout_s: float = 2.0,
                 bus_watchdog_s: float = 0.0, setup_retries: int = SETUP_RETRIES):
        self.port, self.bus, self.actuator = port, bus, actuator
        self.protocol = bus.protocol
        self.firmware = firmware_for(self.protocol)
        self.table = self.firmware.table
        self.ids = tuple(bus.ids)
        self.joints = tuple(Joint(z, d, g, actuator.counts_per_rev)
                            for z, d, g in zip(bus.zero_counts, bus.directions, gear_ratios, strict=True))
        self.tx = Transactions(port, self.protocol, {sid: k + 1 for k, sid in enumerate(self.ids)},
                               retries=retries, retry_budget_s=retry_budget_s)
        self.reboot_timeout_s = reboot_timeout_s
        self.setup_retries = setup_retries  # configure, activate, deactivate, reboot
        # The servos' own watchdog (P2 Bus Watchdog): each stops by itself when no instruction
        # comes for this long, as when the host is killed or hangs. 0: off. P1 has none.
        self.bus_watchdog_s = bus_watchdog_s
        self.watchdog_cleared: tuple[int, ...] = ()  # servos whose watchdog had tripped before configure
        self.state = Lifecycle.UNCONFIGURED
        self.servos: dict[int, ServoInfo] = {}
        self.last_read_errors: dict[int, CommunicationError] = {}
        self._unit_a = self.firmware.current_unit_a
        self._goal, self._limit = self.firmware.goal, self.firmware.limit

    # --- lifecycle -----------------------------------------------------------------------

    def configure(self) -> None:
        """Find every servo, check it is an MX-64 on this firmware, and set it up for
        current mode with torque off. Raises ConfigurationError, DeviceError or
        CommunicationError; the arm stays UNCONFIGURED then."""
        self._require("configure", Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE)
        if self.port.protocol_version != float(self.protocol):
            raise ConfigurationError(
                f"configure: the port speaks Protocol {self.port.protocol_version:.1f} but [dynamixel] protocol "
                f"= {self.protocol}; open it with protocol_version={float(self.protocol)}")
        self.state = Lifecycle.UNCONFIGURED
        self._open()
        with self._setting_up():
            models = self._find_servos()
            self._check_models(models)
            self.servos = {sid: self._configure_servo(sid, models[sid]) for sid in self.ids}
            self.watchdog_cleared = tuple(sid for sid in self.ids if self._arm_watchdog(sid))
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Torque on with a zero setpoint, verified by reading back. On any failure every
        servo is switched off again before the error is raised."""
        self._require("activate", Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        try:
            with self._setting_up():
                for sid in self.ids:
                    self.tx.write(sid, self._goal, 0, "activate")
                    self.firmware.enable_torque_mode(self.tx, sid)
                    self._enable(sid)
        except DynamixelError:
            self._all_off_quietly()
            self.state = Lifecycle.INACTIVE
            raise
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Zero every setpoint, then torque off on EVERY servo, whatever fails on the way;
        raises one ServoErrors at the end naming the servos that could not be reached."""
        if self.state in (Lifecycle.UNCONFIGURED, Lifecycle.FINALIZED):
            return
        with self._setting_up():
            self._turn_off()

    def _turn_off(self) -> None:
        errors: dict[int, Exception] = {}
        goal_error: Exception | None = None
        try:
            # We may be here because a signal cut a transaction short.
            self.port.abandon_transaction()
        except Exception:  # noqa: BLE001 - a dead link fails the writes below, each named
            pass
        # Any failure, not only the bus's: an OSError from the port or a bug in a codec
        # must not skip the servos after it.
        try:
            self.tx.sync_write("deactivate", self._goal, {sid: 0 for sid in self.ids})
        except Exception as e:  # noqa: BLE001
            goal_error = e
        for sid in self.ids:
            try:
                # A servo that shut down reports it in every status; torque off still took.
                self.tx.write(sid, "Torque Enable", 0, "deactivate", allow_alert=True)
            except Exception as e:  # noqa: BLE001
                errors[sid] = e
        if errors:
            # Last resort: one broadcast torque off. It needs no reply, so a servo whose
            # statuses are lost, late or garbled still switches off if it hears it.
            for _ in range(BROADCAST_TRIES):
                try:
                    self.tx.broadcast_write("Torque Enable", 0)
                except Exception:  # noqa: BLE001 - the errors above say what failed
                    pass
        self.state = Lifecycle.INACTIVE
        if errors:
            off = [str(s) for s in self.ids if s not in errors]
            note = f"torque is off on servo(s) {', '.join(off)}" if off else "no servo confirmed torque off"
            note += f"; a broadcast torque off was sent {BROADCAST_TRIES} times to the others"
            if goal_error is not None:
                note += f"; zeroing the goals failed too: {goal_error}"
            raise ServoErrors("deactivate", errors, note)
        if goal_error is not None:
            raise goal_error

    def close(self) -> None:
        """Deactivate if active, then close the port. Safe to call twice."""
        if self.state is Lifecycle.FINALIZED:
            return
        try:
            if self.state is Lifecycle.ACTIVE:
                self.deactivate()
        finally:
            self.state = Lifecycle.FINALIZED
            if self.port.is_open:
                self.port.closePort()

    def __enter__(self) -> Mx64Arm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the cycle (never sleeps) ----------------------------------------------------------

    def read(self, between: Callable[[], None] | None = None) -> ArmState:
        """Joint angles, velocities and torques of every servo from one group read. A servo
        without a usable reply after the retries is listed in `failed` (its values NaN,
        its error in last_read_errors); a servo reporting an error raises DeviceError.
        Another bus's work fits in the replies' wire time: `between` runs once the Sync
        Read is out and after each status but the last (Transactions.group_read)."""
        self._require("read", Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        start, length = self.firmware.block
        replies, failures = self.tx.group_read("read", start, length, self.ids, between)
        stamp = time.monotonic()
        faults = [f for sid, (_, error) in replies.items() if (f := self.tx.fault(sid, error)) is not None]
        if faults:
            self.tx.counters.device_errors += len(faults)
            raise DeviceError("read", faults)
        q, qd, tau = [], [], []
        for sid, joint in zip(self.ids, self.joints):
            values = self._decode(sid, joint, replies[sid][0], start) if sid in replies else None
            if values is None:
                q.append(math.nan), qd.append(math.nan), tau.append(math.nan)
                failures.setdefault(sid, self.tx.comm_error("read: implausible value", sid, COMM_RX_CORRUPT, 1))
            else:
                q.append(values[0]), qd.append(values[1]), tau.append(values[2])
        self.last_read_errors = failures
        return ArmState(tuple(q), tuple(qd), tuple(tau), tuple(s for s in self.ids if s in failures), stamp)

    def write(self, torques_nm: Sequence[float]) -> tuple[float, ...]:
        """Send joint torques (N m) in one Sync Write of the current setpoint, each clipped to
        the servo's limit. Returns the torques actually commanded (clipped, quantized)."""
        self._require("write", Lifecycle.ACTIVE)
        if len(torques_nm) != len(self.ids):
            raise ValueError(f"write: {len(self.ids)} torques needed, got {len(torques_nm)}")
        if not all(math.isfinite(t) for t in torques_nm):
            raise ValueError(f"write: torques must be finite, got {tuple(torques_nm)}")
        kt = self.actuator.torque_constant_nm_per_a
        goals = {sid: units.goal_units(t, joint, kt, self._unit_a, self.servos[sid].goal_limit)
                 for sid, joint, t in zip(self.ids, self.joints, torques_nm)}
        self.tx.sync_write("write", self._goal, goals)
        return tuple(units.units_to_joint_nm(goals[sid], joint, kt, self._unit_a)
                     for sid, joint in zip(self.ids, self.joints))

    # --- faults --------------------------------------------------------------------------

    def hardware_errors(self) -> dict[int, HardwareError]:
        """Each servo's hardware conditions (P2 Hardware Error Status; P1 status bits)."""
        self._require("hardware_errors", Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        out, errors = {}, {}
        for sid in self.ids:
            try:
                out[sid] = self.firmware.hardware_error(self.tx, sid)
            except DynamixelError as e:
                errors[sid] = e
        raise_collected("hardware_errors", errors)
        return out

    def reboot(self, servo_id: int) -> None:
        """Clear a shutdown. P2: the Reboot instruction, a wait until the servo answers
        again, and its settings restored. P1 has no Reboot: the driver restores Torque
        Limit, which the shutdown set to 0. Either way the servo is left torque-off with a
        zero setpoint (call activate() to enable it); DeviceError if the condition lasts.
        Not for the cycle: this one waits."""
        self._require("reboot", Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        if servo_id not in self.ids:
            raise ConfigurationError(f"reboot: servo {servo_id} is not on this arm (IDs {self.ids})",
                                     servo_id=servo_id)
        self._open()
        with self._setting_up():
            self.firmware.reboot(self.tx, servo_id, self._wait_for)
            if self.state is not Lifecycle.UNCONFIGURED:
                info = self.servos[servo_id]
                self.servos[servo_id] = self._configure_servo(servo_id, info.model_number)

    # --- metrics -------------------------------------------------------------------------

    @property
    def counters(self) -> dict[str, int]:
        """Driver counters (per transaction) merged with the port's (per packet, prefixed
        port_); crc_errors are the frames whose CRC or checksum the host found wrong."""
        port = self.port.counters.as_dict()
        return {**self.tx.counters.as_dict(), "crc_errors": port["crc_errors"],
                **{f"port_{k}": v for k, v in port.items()}}

    # --- internals -----------------------------------------------------------------------

    def _require(self, operation: str, *allowed: Lifecycle) -> None:
        if self.state not in allowed:
            raise LifecycleError(f"{operation}() needs the arm {' or '.join(s.name for s in allowed)}, "
                                 f"but it is {self.state.name}")

    def _setting_up(self):
        """No deadline to keep: retry each transaction up to setup_retries, however long."""
        return self.tx.patient(self.setup_retries, math.inf)

    def _open(self) -> None:
        if self.port.is_open:
            return
        try:
            self.port.openPort()
        except TransportError as e:
            raise CommunicationError(f"open {self.port.getPortName()}: {e}", operation="open") from e

    def _find_servos(self) -> dict[int, int]:
        """{ID: model number}; ConfigurationError naming every servo that did not answer."""
        models, missing = {}, {}
        for sid in self.ids:
            try:
                models[sid], error = self.tx.ping(sid)
            except CommunicationError as e:
                missing[sid] = e
                continue
            self.tx.check("configure: ping", sid, error)
        if missing:
            first = next(iter(missing))
            raise ConfigurationError(
                f"configure: {', '.join(self.tx.label(i) for i in missing)} did not answer a Protocol "
                f"{self.protocol}.0 ping at {self.port.getBaudRate()} bps on {self.port.getPortName()}; fix: check "
                "power and cables, and that the ID, baud and firmware protocol match [dynamixel] in the configuration",
                servo_id=first, joint=self.tx.joints[first]) from missing[first]
        for sid in self.ids:
            if models[sid] is None:  # P1: the model is a Read, which needs SRL >= 1
                self._status_return_all(sid)
                models[sid] = self.tx.read(sid, "Model Number", "configure")
        return models

    def _check_models(self, models: dict[int, int]) -> None:
        expected = self.firmware.model_number
        wrong = {sid: m for sid, m in models.items() if m != expected}
        if not wrong:
            return
        found = "; ".join(f"{self.tx.label(s)} is {model_name(m)} (model {m})" for s, m in wrong.items())
        other = 3 - self.protocol
        hint = (f"set [dynamixel] protocol = {other}" if MODEL_NUMBER[other] in wrong.values()
                else "fit MX-64s, or flash their firmware with DYNAMIXEL Wizard")
        first = next(iter(wrong))
        raise ConfigurationError(f"configure: expected {model_name(expected)} (model {expected}): {found}; fix: {hint}",
                                 servo_id=first, joint=self.tx.joints[first])

    def _configure_servo(self, sid: int, model: int) -> ServoInfo:
        op = "configure"
        self._status_return_all(sid)
        self.tx.write(sid, "Torque Enable", 0, op)  # a servo in shutdown raises DeviceError here
        firmware = self.tx.read(sid, "Firmware Version", op)
        self._setting(sid, "Return Delay Time", 0)  # the servo answers at once
        self.firmware.set_mode(self._setting, sid)
        limit = self.firmware.usable_limit(self.tx, sid, self.tx.read(sid, self._limit, op))
        if limit == 0:
            raise ConfigurationError(f"configure: {self.tx.label(sid)}: {self._limit} is 0, so it cannot make "
                                     f"torque; fix: set {self._limit} (and Max Torque on P1) above 0",
                                     servo_id=sid, joint=self.tx.joints[sid])
        goal_limit = units.limit_units(self.actuator.current_limit_a, self._unit_a, self.firmware.goal_cap(limit))
        return ServoInfo(sid, self.tx.joints[sid], model, firmware, limit, goal_limit)

    def _arm_watchdog(self, sid: int) -> bool:
        """Set the servo's bus watchdog (rounded up to its step, at most 127 of them);
        whether it had tripped, the last session having stopped talking with torque on."""
        step = self.firmware.watchdog_step_s
        if step is None:
            return False
        units = min(127, math.ceil(self.bus_watchdog_s / step - 1e-9)) if self.bus_watchdog_s > 0 else 0
        return self.firmware.arm_watchdog(self.tx, sid, units)

    def _status_return_all(self, sid: int) -> None:
        """Status Return Level 2, so that every write is acknowledged. Below 2 a write may
        go unanswered, so a timeout on this one write is judged by reading back."""
        name = "Status Return Level"
        try:
            if self.tx.read(sid, name, "configure", retries=0) == STATUS_RETURN_ALL:
                return
        except CommunicationError:
            pass  # level 0 answers pings only
        try:
            self.tx.write(sid, name, STATUS_RETURN_ALL, "configure", retries=0)
        except CommunicationError as e:
            if e.result != COMM_RX_TIMEOUT:
                raise
        self._verify(sid, name, STATUS_RETURN_ALL, self.tx.read(sid, name, "configure"))

    def _setting(self, sid: int, name: str, value: int) -> None:
        """Write an EEPROM setting only if it differs (EEPROM wears), and check it took."""
        if self.tx.read(sid, name, "configure") == value:
            return
        try:
            self.tx.write(sid, name, value, "configure")
        except DeviceError as e:
            raise ConfigurationError(f"configure: {self.tx.label(sid)} refused {name} = {value} ({e}); "
                                     f"fix: {self.firmware.eeprom_fix}",
                                     servo_id=sid, joint=self.tx.joints[sid]) from e
        self._verify(sid, name, value, self.tx.read(sid, name, "configure"))

    def _verify(self, sid: int, name: str, wanted: int, got: int) -> None:
        if got != wanted:
            raise ConfigurationError(f"configure: {self.tx.label(sid)} kept {name} = {got} after a write of "
                                     f"{wanted}; the setting was refused", servo_id=sid, joint=self.tx.joints[sid])

    def _enable(self, sid: int) -> None:
        for _ in range(self.tx.retries + 1):
            self.tx.write(sid, "Torque Enable", 1, "activate")
            on = self.tx.read(sid, "Torque Enable", "activate") == 1
            if on and self.firmware.torque_mode_on(self.tx, sid):
                return
        raise ConfigurationError(f"activate: {self.tx.label(sid)} reads Torque Enable = 0 after enabling it; "
                                 "the servo refused torque", servo_id=sid, joint=self.tx.joints[sid])

    def _all_off_quietly(self) -> None:
        for sid in self.ids:
            try:
                self.tx.write(sid, "Torque Enable", 0, "activate rollback", allow_alert=True, retries=0)
            except DynamixelError:
                pass  # the error being raised is the one that matters

    def _wait_for(self, sid: int) -> None:
        deadline = time.monotonic() + self.reboot_timeout_s
        while True:
            try:
                self.tx.ping(sid, retries=0)
                return
            except CommunicationError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(REBOOT_POLL_S)

    def _decode(self, sid: int, joint: Joint, data: bytes, start: int) -> tuple[float, float, float] | None:
        fw = self.firmware
        try:
            raw = [units.decode_bytes(r, data, r.address - start) for r in (fw.position, fw.velocity, fw.effort)]
        except ValueError:  # no valid encoding (P1 sign-magnitude above 0x7FF)
            return None
        return fw.joint_values(*raw, joint, self.actuator)
