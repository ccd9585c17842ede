"""The host side of the wheel boards: configure, enable, sync, read, write torque.

A control cycle is `sync()`, `read(timeout)`, compute, `write_torque()`. `read` waits at
most its timeout for the two boards' replies to the last SYNC and returns what came, as
ros2_control's read() reports rather than blocks; nothing here sleeps. Counts become wheel
angles (unwrapped across the 32-bit wrap) and torques become motor currents through the
gear ratio and torque constant of the configuration.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol

import can
from mobets.drivers.wheels import frames as f
from mobets.drivers.wheels.can_io import from_can_message, to_can_message
from mobets.drivers.wheels.errors import BoardFault, BoardMissing, ProtocolMismatch
from mobets.drivers.wheels.board_clock import BoardClock
from mobets.drivers.wheels.unwrap import CounterUnwrapper

SIDES = ("right", "left")  # the order of theta: theta_R, theta_L


class WheelDrive(Protocol):
    """What the host needs of a wheel's motor and gear, as read-only attributes: any object
    that has them will do (mobets passes its `WheelActuatorConfig`)."""

    @property
    def gear_ratio(self) -> float: ...  # motor turns per wheel turn
    @property
    def counts_per_wheel_rev(self) -> float: ...
    @property
    def motor_torque_constant_nm_per_a(self) -> float: ...
    @property
    def current_limit_a(self) -> float: ...

_LATE_DRAIN = 64  # frames still taken after a deadline, so a flooded bus cannot hold read()


@dataclass(frozen=True)
class BusSettings:
    """How the host runs the boards; the motor itself is a WheelDrive."""

    right_node: int = 1
    left_node: int = 2
    watchdog_s: float = 0.05  # 25 periods at 500 Hz (docs/wheel-protocol.md, "The watchdog")
    heartbeat_s: float = 0.1
    presence_timeout_s: float = 0.5  # configure() waits this long for both boards
    # ... sending a missing board its CONFIG again this many times in that time: one lost
    # acknowledgement or heartbeat on a lossy link must not keep the robot from starting
    config_tries: int = 5
    send_timeout_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("right_node", "left_node"):
            if not 1 <= getattr(self, name) <= f.MAX_NODE:
                raise ValueError(f"{name} must be in 1..{f.MAX_NODE}")
        if self.right_node == self.left_node:
            raise ValueError("the two boards need different node IDs")
        if not 0.001 <= self.watchdog_s <= 65.535:
            raise ValueError("watchdog_s must be in [0.001, 65.535] (a u16 in ms)")
        if not 0.0 <= self.heartbeat_s <= 65.535:
            raise ValueError("heartbeat_s must be in [0, 65.535] (a u16 in ms; 0 is off)")
        if self.presence_timeout_s <= 0 or self.send_timeout_s <= 0:
            raise ValueError("timeouts must be > 0")
        if self.config_tries < 1:
            raise ValueError("config_tries must be >= 1")


@dataclass(frozen=True)
class WheelState:
    """One wheel at the instant of a SYNC."""

    count: int  # continuous (unwrapped) encoder count
    angle_rad: float
    velocity_rad_s: float
    current_a: float
    torque_nm: float  # wheel side, estimated from the measured current
    flags: f.StatusFlag
    latched_at: float  # when the board latched it, on the host's clock (board_clock.BoardClock)


@dataclass(frozen=True)
class WheelReading:
    """What arrived for one SYNC. A side is missing when either of its frames was."""

    cycle: int
    states: Mapping[str, WheelState]
    faults: Mapping[str, f.Fault]  # sides with latched faults, as last reported

    @property
    def right(self) -> WheelState | None:
        return self.states.get("right")

    @property
    def left(self) -> WheelState | None:
        return self.states.get("left")

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(s for s in SIDES if s not in self.states)

    @property
    def complete(self) -> bool:
        return not self.missing

    @property
    def confirmed_faults(self) -> Mapping[str, f.Fault]:
        """The reported faults of the sides whose DRIVE frame for this SYNC agrees (its FAULT
        flag): slcan's lines carry no checksum, and one bit flipped in a heartbeat's or a
        STATUS's faults once stopped a healthy run. A real fault shows in both within a
        cycle (the board flags every DRIVE frame while one is latched); a report the
        board's own state does not bear out stands until its next heartbeat corrects it."""
        return MappingProxyType({side: fault for side, fault in self.faults.items()
                                 if side in self.states and self.states[side].flags & f.StatusFlag.FAULT})

    def raise_for_status(self) -> None:
        """:raises BoardFault: a board reports faults its state bears out (confirmed_faults).
        :raises BoardMissing: a side is missing."""
        if self.confirmed_faults:
            raise BoardFault(self.confirmed_faults)
        if self.missing:
            raise BoardMissing(self.missing, f"state for cycle {self.cycle}")


@dataclass
class WheelBusCounters:
    frames_sent: int = 0
    frames_received: int = 0
    bad_frames: int = 0  # ours by identifier, malformed payload
    foreign_frames: int = 0  # another device's, or another node's
    stale_frames: int = 0  # replies to an older SYNC, or duplicates
    timeouts: int = 0  # read() or configure() that ended incomplete
    fault_reports: int = 0  # STATUS frames that raised a fault
    clamped_setpoints: int = 0


@dataclass
class _Collect:
    cycle: int
    encoder: dict[str, f.EncoderState] = field(default_factory=dict)
    drive: dict[str, f.DriveState] = field(default_factory=dict)

    def complete(self) -> bool:
        return len(self.encoder) == len(self.drive) == len(SIDES)


class WheelBoards:
    """The two wheel boards on one CAN bus.

    :param bus: any python-can bus (slcan, socketcan, virtual); the caller owns it.
    :param config: the wheel actuators: gear ratio, encoder counts, torque constant, limit.
    :param settings: node IDs, watchdog and heartbeat, timeouts.
    :param clock: monotonic seconds, for deadlines and heartbeat ages.
    """

    def __init__(self, bus: can.BusABC, config: WheelDrive, settings: BusSettings = BusSettings(),
                 clock: Callable[[], float] = time.monotonic):
        self.bus = bus
        self.config = config
        self.settings = settings
        self._clock = clock
        self.nodes: Mapping[str, int] = MappingProxyType({"right": settings.right_node, "left": settings.left_node})
        self._side_of = {node: side for side, node in self.nodes.items()}
        self.rad_per_count = 2 * math.pi / config.counts_per_wheel_rev
        self.nm_per_ma = config.motor_torque_constant_nm_per_a * config.gear_ratio / 1000.0
        self.current_limit_ma = math.floor(config.current_limit_a * 1000.0 + 1e-9)
        if self.current_limit_ma > f.I16_RANGE[1]:
            raise ValueError(f"current_limit_a = {config.current_limit_a} A exceeds the protocol's i16 mA setpoint")
        self.counters = WheelBusCounters()
        self._unwrap = {side: CounterUnwrapper() for side in SIDES}
        self._board_clocks = {side: BoardClock() for side in SIDES}
        self._synced_at = 0.0  # the host's stamp of the last SYNC, taken just before its write
        self._faults = {side: f.Fault.NONE for side in SIDES}
        self._heartbeats: dict[str, f.Heartbeat] = {}
        self._heartbeat_at: dict[str, float] = {}
        self._acks: dict[str, f.ConfigAck] = {}
        self._cycle = -1
        self._awaited: int | None = None
        self._collect: _Collect | None = None  # the replies to the last SYNC taken in so far

    # --- lifecycle -------------------------------------------------------------------------

    def configure(self, timeout: float | None = None) -> Mapping[str, f.Heartbeat]:
        """Send each board its watchdog and heartbeat, and wait for both to acknowledge.

        :returns: each side's heartbeat, which the boards send after a CONFIG.
        :raises BoardMissing: a board sent no acknowledgement or heartbeat in time.
        :raises ProtocolMismatch: a board has another protocol version, or other settings.
        """
        watchdog_ms = round(self.settings.watchdog_s * 1000)
        heartbeat_ms = round(self.settings.heartbeat_s * 1000)
        self._acks.clear()
        self._heartbeats.clear()
        self._board_clocks = {side: BoardClock() for side in SIDES}  # learnt afresh each session

        def missing_sides() -> tuple[str, ...]:
            return tuple(s for s in SIDES if s not in self._acks or s not in self._heartbeats)

        tries = self.settings.config_tries
        each = (self.settings.presence_timeout_s if timeout is None else timeout) / tries
        for _ in range(tries):
            for side in missing_sides():  # a CONFIG again only where its answer was lost
                self._send(f.encode_config(self.nodes[side], watchdog_ms, heartbeat_ms))
            self._wait(lambda: not missing_sides(), each, None)
            if not missing_sides():
                break
        missing = missing_sides()
        if missing:
            self.counters.timeouts += 1
            raise BoardMissing(missing, "configuration acknowledgement and heartbeat")
        for side in SIDES:
            ack, beat = self._acks[side], self._heartbeats[side]
            if beat.protocol_version != f.PROTOCOL_VERSION:
                raise ProtocolMismatch(f"{side} board speaks protocol {beat.protocol_version}, "
                                       f"this host {f.PROTOCOL_VERSION}")
            if (ack.watchdog_ms, ack.heartbeat_ms) != (watchdog_ms, heartbeat_ms):
                raise ProtocolMismatch(f"{side} board runs watchdog {ack.watchdog_ms} ms, heartbeat "
                                       f"{ack.heartbeat_ms} ms; sent {watchdog_ms} ms, {heartbeat_ms} ms")
        return MappingProxyType(dict(self._heartbeats))

    def enable(self) -> None:
        """Enable both boards. Send setpoints within the watchdog time from now on."""
        for node in self.nodes.values():
            self._send(f.encode_nmt(f.Command.ENABLE, node))

    def disable(self) -> None:
        for node in self.nodes.values():
            self._send(f.encode_nmt(f.Command.DISABLE, node))

    def emergency_stop(self) -> None:
        """One broadcast DISABLE: the highest-priority frame there is, to every board."""
        self._send(f.encode_nmt(f.Command.DISABLE, 0))

    def clear_faults(self) -> None:
        """Clear the boards' latched faults; they stay disabled until enable()."""
        for node in self.nodes.values():
            self._send(f.encode_nmt(f.Command.CLEAR_FAULTS, node))

    # --- the cycle -------------------------------------------------------------------------

    def sync(self, cycle: int | None = None) -> int:
        """Broadcast SYNC: every board latches now and replies. Returns the cycle byte sent."""
        self._cycle = (self._cycle + 1) & 0xFF if cycle is None else cycle & 0xFF
        self._awaited = self._cycle
        self._collect = _Collect(self._cycle)
        # Stamped before the write: whatever holds the host up between the two (a preempted
        # vCPU) then only adds to the delay the boards' clocks are mapped through, whose
        # least is taken (board_clock.py). Stamped after, one stall of 3 ms became the least
        # delay, and every latch for the next 2 s was placed 3 ms early.
        self._synced_at = self._clock()
        self._send(f.encode_sync(self._cycle))
        return self._cycle

    def take_arrived(self) -> None:
        """Take in the replies that have arrived so far, without waiting: the next read()
        then waits only for the rest. A caller busy with another bus calls it meanwhile."""
        if self._collect is not None:
            self._wait(self._collect.complete, 0.0, self._collect)

    def read(self, timeout: float) -> WheelReading:
        """The boards' state for the last sync(), waiting at most `timeout` seconds for it.

        Returns what arrived: a side whose ENCODER or DRIVE frame is missing is left out
        (see WheelReading.missing); faults reported meanwhile are in WheelReading.faults.
        """
        if self._awaited is None:
            raise RuntimeError("read() before sync(): there is no cycle to wait for")
        collect = self._collect if self._collect is not None else _Collect(self._awaited)
        self._collect = None  # a second read of the same SYNC collects afresh
        self._wait(collect.complete, timeout, collect)
        if not collect.complete():
            self.counters.timeouts += 1
        states = {side: self._state(collect.encoder[side], collect.drive[side])
                  for side in SIDES if side in collect.encoder and side in collect.drive}
        faults = {side: fault for side, fault in self._faults.items() if fault}
        return WheelReading(collect.cycle, MappingProxyType(states), MappingProxyType(faults))

    def write_torque(self, right_nm: float, left_nm: float) -> tuple[int, int]:
        """Wheel-side torques to motor-current setpoints; returns the mA sent (right, left).

        Torques beyond the current limit are clamped here (and counted), so the host knows
        what it asked for; the boards clamp again.
        """
        sent = []
        for side, torque in zip(SIDES, (right_nm, left_nm)):
            ma = self.torque_to_current_ma(torque)
            self._send(f.encode_setpoint(self.nodes[side], ma))
            sent.append(ma)
        return sent[0], sent[1]

    def poll(self, timeout: float = 0.0) -> int:
        """Take in what has arrived (heartbeats, faults) without a SYNC; returns frames seen."""
        before = self.counters.frames_received
        self._wait(lambda: False, timeout, None)
        return self.counters.frames_received - before

    # --- conversions and views -------------------------------------------------------------

    def torque_to_current_ma(self, torque_nm: float) -> int:
        if not math.isfinite(torque_nm):
            raise ValueError(f"torque {torque_nm!r} N m is not finite; refusing to send it")
        ma = round(torque_nm / self.nm_per_ma)
        if abs(ma) > self.current_limit_ma:
            self.counters.clamped_setpoints += 1
            ma = max(-self.current_limit_ma, min(self.current_limit_ma, ma))
        return ma

    @property
    def faults(self) -> Mapping[str, f.Fault]:
        """Each side's latched faults, as last reported by STATUS or heartbeat."""
        return MappingProxyType(dict(self._faults))

    @property
    def heartbeats(self) -> Mapping[str, f.Heartbeat]:
        return MappingProxyType(dict(self._heartbeats))

    def heartbeat_age(self, side: str) -> float | None:
        """Seconds since that board's last heartbeat was taken in (None: never)."""
        at = self._heartbeat_at.get(side)
        return None if at is None else self._clock() - at

    # --- internals -------------------------------------------------------------------------

    def _state(self, enc: f.EncoderState, drive: f.DriveState) -> WheelState:
        side = self._side_of[enc.node]
        count = self._unwrap[side].count
        assert count is not None  # updated when the frame was taken in
        current_a = drive.current_ma / 1000.0
        latched_at = self._board_clocks[side].latch_time(drive.latched_us, self._synced_at)
        return WheelState(count, count * self.rad_per_count, enc.velocity_cps * self.rad_per_count,
                          current_a, drive.current_ma * self.nm_per_ma, drive.flags, latched_at)

    def _send(self, frame: f.RawFrame) -> None:
        self.bus.send(to_can_message(frame), timeout=self.settings.send_timeout_s)
        self.counters.frames_sent += 1

    def _wait(self, done: Callable[[], bool], timeout: float, collect: _Collect | None) -> None:
        deadline = self._clock() + max(0.0, timeout)
        late = 0
        while not done():
            remaining = deadline - self._clock()
            if remaining <= 0:
                late += 1
                if late > _LATE_DRAIN:
                    break
            msg = self.bus.recv(timeout=max(0.0, remaining))
            if msg is None:
                break  # recv waited out the time left
            self._take(msg, collect)

    def _take(self, msg: can.Message, collect: _Collect | None) -> None:
        self.counters.frames_received += 1
        try:
            message = f.decode(*from_can_message(msg))
        except f.UnknownFrame:
            self.counters.foreign_frames += 1
            return
        except f.MalformedFrame:
            self.counters.bad_frames += 1
            return
        side = self._side_of.get(getattr(message, "node", -1))
        if side is None or isinstance(message, (f.NmtCommand, f.Sync, f.Setpoint)) or type(message) is f.Config:
            self.counters.foreign_frames += 1  # another node, or another host's commands
        elif isinstance(message, f.EncoderState):
            self._take_encoder(side, message, collect)
        elif isinstance(message, f.DriveState):
            if collect is None or message.cycle != collect.cycle or side in collect.drive:
                self.counters.stale_frames += 1
            else:
                collect.drive[side] = message
        elif isinstance(message, f.Status):
            self._faults[side] = message.faults
            if message.raised:
                self.counters.fault_reports += 1
        elif isinstance(message, f.Heartbeat):
            previous = self._heartbeats.get(side)
            if previous is not None and message.uptime_ms < previous.uptime_ms:
                self._board_clocks[side] = BoardClock()  # it restarted, and its clock with it
            self._heartbeats[side] = message
            self._heartbeat_at[side] = self._clock()
            self._faults[side] = message.faults
        elif isinstance(message, f.ConfigAck):
            self._acks[side] = message

    def _take_encoder(self, side: str, message: f.EncoderState, collect: _Collect | None) -> None:
        if collect is None or message.cycle != collect.cycle or side in collect.encoder:
            self.counters.stale_frames += 1
            return
        collect.encoder[side] = message
        self._unwrap[side].update(message.count)
