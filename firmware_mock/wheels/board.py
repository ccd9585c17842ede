"""One emulated wheel board: the device side of docs/wheel-protocol.md, with state.

The board counts an encoder on the motor shaft into a 32-bit counter that wraps, latches
it on SYNC, drives a current (the setpoint clamped at the limit) while enabled, trips its
watchdog when setpoints stop, latches faults and reports them, and sends heartbeats.

Two sides call it. The bus (an SLCAN adapter's simulated bus, or a python-can bus through
`BoardsOnBus`) calls `receive(frame, now)` and `tick(now)`, which return the frames to send
as (time, frame) pairs. The physics calls `set_wheel_state(angle, velocity)` and reads
`wheel_torque_nm`. They may run on different threads, hence the lock.

Times are seconds on whatever clock the caller uses; the board only compares them. A bus
that simulates ahead may hand the board a frame stamped later than the next tick, so
nothing here assumes that `now` never goes back.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace

import mobets.drivers.wheels.frames as f

from mobets.core.config import WheelActuatorConfig

Output = list[tuple[float, f.RawFrame]]
_TICK = 1e-6  # the board's timer resolution: times closer than this are the same instant


@dataclass(frozen=True)
class BoardConfig:
    node: int
    gear_ratio: float
    counts_per_motor_rev: int
    torque_constant_nm_per_a: float
    current_limit_a: float
    velocity_window_s: float
    watchdog_s: float = 0.1  # power-on defaults, until the host sends CONFIG
    heartbeat_s: float = 0.1
    initial_count: int = 0  # the counter's value at power-on (its zero is arbitrary)
    supply_v: float = 12.0
    undervoltage_v: float = 9.0
    processing_delay_s: float = 20e-6  # from a frame's last bit to the reply being ready

    def __post_init__(self) -> None:
        if not 1 <= self.node <= f.MAX_NODE:
            raise ValueError(f"node must be in 1..{f.MAX_NODE}")
        if min(self.gear_ratio, self.counts_per_motor_rev, self.torque_constant_nm_per_a,
               self.current_limit_a, self.velocity_window_s, self.watchdog_s) <= 0:
            raise ValueError("gear ratio, counts, torque constant, current limit, window and watchdog must be > 0")

    @classmethod
    def from_actuator(cls, node: int, wheel: WheelActuatorConfig, **overrides: object) -> BoardConfig:
        base = cls(node=node, gear_ratio=wheel.gear_ratio, counts_per_motor_rev=wheel.encoder_counts_per_motor_rev,
                   torque_constant_nm_per_a=wheel.motor_torque_constant_nm_per_a,
                   current_limit_a=wheel.current_limit_a, velocity_window_s=wheel.velocity_window_s)
        return replace(base, **overrides)  # type: ignore[arg-type]


class WheelBoard:
    def __init__(self, config: BoardConfig, boot_time: float | None = None):
        self.config = config
        self._lock = threading.Lock()
        self._counts_per_rad = config.counts_per_motor_rev * config.gear_ratio / (2 * math.pi)
        self._limit_ma = math.floor(config.current_limit_a * 1000.0 + 1e-9)
        self._boot: float | None = boot_time
        self._next_heartbeat = boot_time
        self.watchdog_s = config.watchdog_s
        self.heartbeat_s = config.heartbeat_s
        self._angle = 0.0
        self._velocity = 0.0
        self._supply_v = config.supply_v
        self._enabled = False
        self._setpoint_ma = 0
        self._last_setpoint_at = 0.0
        self._faults = f.Fault.NONE
        self._outbox: Output = []
        self.frames_received = 0
        self.bad_frames = 0
        self.setpoints_received = 0
        # Off the bus (a cable pulled, a transceiver dead): it hears nothing and is not
        # heard, while its own clock runs on, so its watchdog stops the motor.
        self.connected = True
        # Setpoints the host put on the wire for this board, heard or not: what lock-step
        # counts a cycle by (a board off the bus must not hold the cycle, nor the frames
        # the host sends after its setpoint).
        self.setpoints_sent = 0
        # What the board's CAN controller lets through: broadcasts and its own commands.
        # Other nodes' frames and every board's replies never reach its firmware.
        self._accepted = frozenset((f.NMT, f.SYNC, f.SETPOINT + config.node, f.CONFIG + config.node))

    # --- the physics' side ------------------------------------------------------------------

    def set_wheel_state(self, angle_rad: float, velocity_rad_s: float) -> None:
        """The wheel's true angle and rate; the encoder counts from them."""
        with self._lock:
            self._angle, self._velocity = float(angle_rad), float(velocity_rad_s)

    @property
    def motor_current_a(self) -> float:
        with self._lock:
            return self._current_ma() / 1000.0

    @property
    def wheel_torque_nm(self) -> float:
        """Torque at the wheel: the driven current through k_t and the gear ratio."""
        with self._lock:
            c = self.config
            return self._current_ma() / 1000.0 * c.torque_constant_nm_per_a * c.gear_ratio

    # --- what a bench can do to the hardware ------------------------------------------------

    def inject_fault(self, fault: f.Fault, now: float) -> None:
        """Raise a fault the hardware would detect (overcurrent, encoder, overtemperature)."""
        with self._lock:
            self._raise(f.Fault(fault), now)

    def set_supply_voltage(self, volts: float, now: float) -> None:
        with self._lock:
            self._supply_v = float(volts)
            if self._supply_v < self.config.undervoltage_v:
                self._raise(f.Fault.UNDERVOLTAGE, now)

    # --- inspection --------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def faults(self) -> f.Fault:
        return self._faults

    @property
    def setpoint_ma(self) -> int:
        return self._setpoint_ma

    @property
    def state(self) -> f.BoardState:
        with self._lock:
            return self._state()

    @property
    def count(self) -> int:
        """The raw 32-bit counter as it stands now."""
        with self._lock:
            return self._count()

    # --- the bus' side ------------------------------------------------------------------------

    def receive(self, frame: f.RawFrame, now: float) -> Output:
        """Handle one standard data frame seen on the bus at `now` (its last bit)."""
        with self._lock:
            self._advance(now)
            if frame[0] == f.SETPOINT + self.config.node:
                self.setpoints_sent += 1
            if not self.connected:
                return self._drain(heard=False)
            self.frames_received += 1
            if frame[0] not in self._accepted:  # the CAN controller's acceptance filter
                return self._drain()
            try:
                msg = f.decode(*frame)
            except f.UnknownFrame:
                return self._drain()
            except f.MalformedFrame:
                self.bad_frames += 1
                return self._drain()
            self._handle(msg, now)
            return self._drain()

    def tick(self, now: float) -> Output:
        """Time passes: the watchdog, the heartbeat, and faults raised meanwhile."""
        with self._lock:
            self._advance(now)
            return self._drain(heard=self.connected)

    # --- internals (called with the lock held) -------------------------------------------------

    def _handle(self, msg: f.Message, now: float) -> None:
        c, reply_at = self.config, now + self.config.processing_delay_s
        if isinstance(msg, f.Sync):
            self._latch(msg.cycle, now, reply_at)
        elif isinstance(msg, f.Setpoint) and msg.node == c.node:
            self.setpoints_received += 1
            if self._enabled:
                self._setpoint_ma = msg.current_ma
                self._last_setpoint_at = now
        elif isinstance(msg, f.NmtCommand) and msg.node in (0, c.node):
            self._command(msg.command, now, reply_at)
        elif type(msg) is f.Config and msg.node == c.node:
            self.watchdog_s, self.heartbeat_s = msg.watchdog_ms / 1000.0, msg.heartbeat_ms / 1000.0
            self._send(reply_at, f.encode_config_ack(c.node, msg.watchdog_ms, msg.heartbeat_ms))
            self._send(reply_at, self._heartbeat(reply_at))
            self._next_heartbeat = now + self.heartbeat_s
        # everything else is another node's, or a board's reply: not for us

    def _command(self, command: f.Command, now: float, reply_at: float) -> None:
        if command is f.Command.ENABLE:
            if self._faults:
                self._send(reply_at, self._status(f.Fault.NONE))  # refused: say why
                return
            self._enabled, self._setpoint_ma, self._last_setpoint_at = True, 0, now
        elif command is f.Command.DISABLE:
            self._enabled, self._setpoint_ma = False, 0
        else:
            persisting = f.Fault.UNDERVOLTAGE if self._supply_v < self.config.undervoltage_v else f.Fault.NONE
            self._faults &= persisting
            self._send(reply_at, self._status(f.Fault.NONE))

    def _latch(self, cycle: int, now: float, reply_at: float) -> None:
        c = self.config
        # its own microsecond clock at the latch, from power-up: the host's map to its own
        latched_us = round((now - (self._boot or 0.0)) * 1e6) & 0xFFFF
        # The board counts over its window: one count per window is the velocity resolution.
        per_window = round(self._velocity * self._counts_per_rad * c.velocity_window_s)
        velocity = round(per_window / c.velocity_window_s)
        velocity = max(f.I24_RANGE[0], min(f.I24_RANGE[1], velocity))
        flags = f.StatusFlag.NONE
        if self._enabled:
            flags |= f.StatusFlag.ENABLED
            if abs(self._setpoint_ma) > self._limit_ma:
                flags |= f.StatusFlag.CURRENT_LIMITED
        if self._faults:
            flags |= f.StatusFlag.FAULT
        self._send(reply_at, f.encode_encoder_state(c.node, self._count(), velocity, cycle))
        self._send(reply_at, f.encode_drive_state(c.node, self._current_ma(), flags, cycle, latched_us))

    def _advance(self, now: float) -> None:
        if self._boot is None:
            self._boot = self._next_heartbeat = now
        if self._enabled and now - self._last_setpoint_at > self.watchdog_s:
            self._raise(f.Fault.WATCHDOG, now)
        if self.heartbeat_s > 0 and self._next_heartbeat is not None and now >= self._next_heartbeat - _TICK:
            self._send(now, self._heartbeat(now))
            # Scheduled from an anchor by whole periods, so float steps do not drift; a
            # stalled caller gets one beat, not a burst of the ones it missed.
            periods = max(1, math.floor((now - self._next_heartbeat) / self.heartbeat_s + _TICK) + 1)
            self._next_heartbeat += periods * self.heartbeat_s

    def _raise(self, fault: f.Fault, now: float) -> None:
        if self._boot is None:
            self._boot = self._next_heartbeat = now
        new = fault & ~self._faults
        self._faults |= fault
        self._enabled, self._setpoint_ma = False, 0  # any fault stops the motor
        if new:
            self._send(now + self.config.processing_delay_s, self._status(new))

    def _current_ma(self) -> int:
        if not self._enabled:
            return 0
        return max(-self._limit_ma, min(self._limit_ma, self._setpoint_ma))

    def _count(self) -> int:
        return (self.config.initial_count + round(self._angle * self._counts_per_rad)) & 0xFFFFFFFF

    def _state(self) -> f.BoardState:
        if self._faults:
            return f.BoardState.FAULT
        return f.BoardState.ENABLED if self._enabled else f.BoardState.DISABLED

    def _status(self, raised: f.Fault) -> f.RawFrame:
        supply_mv = max(0, min(0xFFFF, round(self._supply_v * 1000)))
        return f.encode_status(self.config.node, self._faults, raised, supply_mv)

    def _heartbeat(self, now: float) -> f.RawFrame:
        uptime_ms = max(0, math.floor((now - (self._boot or 0.0)) * 1000 + _TICK)) & 0xFFFFFFFF
        return f.encode_heartbeat(self.config.node, self._state(), self._faults, uptime_ms)

    def _send(self, at: float, frame: f.RawFrame) -> None:
        self._outbox.append((at, frame))

    def _drain(self, heard: bool = True) -> Output:
        out, self._outbox = self._outbox, []
        return out if heard else []
