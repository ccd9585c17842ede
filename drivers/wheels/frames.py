"""Wheel-board CAN frames (docs/wheel-protocol.md): pure codecs, no I/O, no python-can.

A frame is `(arbitration_id, data)`. `encode_*` build one from plain values, `encode` from
a message, and `decode` turns one back into a frozen message dataclass or raises:
`UnknownFrame` when the identifier is not this protocol's (another device on the bus),
`MalformedFrame` when it is but the payload cannot be one of ours. Decoding is strict, so
that whatever decodes re-encodes to the same bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import Enum, IntEnum, IntFlag
from typing import Union

PROTOCOL_VERSION = 2  # 2: DRIVE carries the board's clock at the latch
MAX_NODE = 127
MAX_DLC = 8

RawFrame = tuple[int, bytes]

# Function codes: bits 10..7 of the identifier, the node in bits 6..0 (CANopen's COB-ID).
NMT = 0x000
SYNC = 0x080  # node 0: SYNC; nodes 1..127: STATUS (as CANopen's SYNC and EMCY share it)
STATUS = 0x080
ENCODER = 0x180
SETPOINT = 0x200
DRIVE = 0x280
CONFIG_ACK = 0x580
CONFIG = 0x600
HEARTBEAT = 0x700
FUNCTION_MASK = 0x780
NODE_MASK = 0x07F
MAX_STANDARD_ID = 0x7FF

_U8, _U16, _U32 = 0xFF, 0xFFFF, 0xFFFFFFFF
I16_RANGE = (-(1 << 15), (1 << 15) - 1)
I24_RANGE = (-(1 << 23), (1 << 23) - 1)


class FrameError(ValueError):
    """A frame that cannot be decoded; `arbitration_id` and `data` say which."""

    def __init__(self, message: str, arbitration_id: int, data: bytes):
        super().__init__(f"{message} (id 0x{arbitration_id:03X}, data {bytes(data).hex(' ') or '-'})")
        self.arbitration_id = arbitration_id
        self.data = bytes(data)


class UnknownFrame(FrameError):
    """The identifier belongs to no frame of this protocol."""


class MalformedFrame(FrameError):
    """The identifier is ours but the payload is not: wrong length, reserved bits, bad codes."""


class Command(IntEnum):
    ENABLE = 0x01
    DISABLE = 0x02
    CLEAR_FAULTS = 0x03


class BoardState(IntEnum):
    DISABLED = 0
    ENABLED = 1
    FAULT = 2


class Fault(IntFlag):
    NONE = 0
    OVERCURRENT = 0x01
    WATCHDOG = 0x02
    ENCODER = 0x04
    UNDERVOLTAGE = 0x08
    OVERTEMPERATURE = 0x10


class StatusFlag(IntFlag):
    NONE = 0
    ENABLED = 0x01
    FAULT = 0x02
    CURRENT_LIMITED = 0x04


FAULT_BITS = 0x1F
STATUS_FLAG_BITS = 0x07


def _check(name: str, value: int, lo: int, hi: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise ValueError(f"{name} = {value!r} is outside [{lo}, {hi}]")


def _check_node(node: int, broadcast_ok: bool = False) -> None:
    _check("node", node, 0 if broadcast_ok else 1, MAX_NODE)


def _check_bits(name: str, value: int, allowed: int) -> None:
    _check(name, int(value), 0, _U8)
    if int(value) & ~allowed:
        raise ValueError(f"{name} = 0x{int(value):02X} sets reserved bits (allowed 0x{allowed:02X})")


# --- messages ----------------------------------------------------------------------------


@dataclass(frozen=True)
class NmtCommand:
    command: Command
    node: int  # 0: every board

    def __post_init__(self) -> None:
        object.__setattr__(self, "command", Command(self.command))
        _check_node(self.node, broadcast_ok=True)


@dataclass(frozen=True)
class Sync:
    cycle: int

    def __post_init__(self) -> None:
        _check("cycle", self.cycle, 0, _U8)


@dataclass(frozen=True)
class Status:
    node: int
    faults: Fault
    raised: Fault
    supply_mv: int

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check_bits("faults", self.faults, FAULT_BITS)
        _check_bits("raised", self.raised, FAULT_BITS)
        if int(self.raised) & ~int(self.faults):
            raise ValueError(f"raised 0x{int(self.raised):02X} is not within faults 0x{int(self.faults):02X}")
        _check("supply_mv", self.supply_mv, 0, _U16)
        object.__setattr__(self, "faults", Fault(self.faults))
        object.__setattr__(self, "raised", Fault(self.raised))


@dataclass(frozen=True)
class EncoderState:
    node: int
    count: int  # u32, wraps
    velocity_cps: int  # counts/s over the board's window, i24
    cycle: int

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check("count", self.count, 0, _U32)
        _check("velocity_cps", self.velocity_cps, *I24_RANGE)
        _check("cycle", self.cycle, 0, _U8)


@dataclass(frozen=True)
class DriveState:
    node: int
    current_ma: int
    flags: StatusFlag
    cycle: int
    latched_us: int  # the board's microsecond clock when the SYNC latched it, modulo 2^16

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check("current_ma", self.current_ma, *I16_RANGE)
        _check_bits("flags", self.flags, STATUS_FLAG_BITS)
        _check("cycle", self.cycle, 0, _U8)
        _check("latched_us", self.latched_us, 0, _U16)
        object.__setattr__(self, "flags", StatusFlag(self.flags))


@dataclass(frozen=True)
class Setpoint:
    node: int
    current_ma: int

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check("current_ma", self.current_ma, *I16_RANGE)


@dataclass(frozen=True)
class Config:
    node: int
    watchdog_ms: int  # 1..65535: the watchdog cannot be turned off over the bus
    heartbeat_ms: int  # 0 turns the heartbeat off

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check("watchdog_ms", self.watchdog_ms, 1, _U16)
        _check("heartbeat_ms", self.heartbeat_ms, 0, _U16)


@dataclass(frozen=True)
class ConfigAck(Config):
    """The configuration in effect, as the board reports it."""


@dataclass(frozen=True)
class Heartbeat:
    node: int
    state: BoardState
    faults: Fault
    uptime_ms: int
    protocol_version: int = PROTOCOL_VERSION

    def __post_init__(self) -> None:
        _check_node(self.node)
        object.__setattr__(self, "state", BoardState(self.state))
        _check_bits("faults", self.faults, FAULT_BITS)
        object.__setattr__(self, "faults", Fault(self.faults))
        _check("uptime_ms", self.uptime_ms, 0, _U32)
        _check("protocol_version", self.protocol_version, 0, _U8)


Message = Union[NmtCommand, Sync, Status, EncoderState, DriveState, Setpoint, Config, ConfigAck, Heartbeat]


# --- encoding ----------------------------------------------------------------------------


def encode(msg: Message) -> RawFrame:
    """The frame of any message; the message validated its fields when it was built."""
    if isinstance(msg, NmtCommand):
        return NMT, struct.pack("<BB", msg.command, msg.node)
    if isinstance(msg, Sync):
        return SYNC, struct.pack("<B", msg.cycle)
    if isinstance(msg, Status):
        return STATUS + msg.node, struct.pack("<BBH", msg.faults, msg.raised, msg.supply_mv)
    if isinstance(msg, EncoderState):
        data = struct.pack("<I", msg.count) + msg.velocity_cps.to_bytes(3, "little", signed=True)
        return ENCODER + msg.node, data + bytes([msg.cycle])
    if isinstance(msg, DriveState):
        return DRIVE + msg.node, struct.pack("<hBBH", msg.current_ma, msg.flags, msg.cycle, msg.latched_us)
    if isinstance(msg, Setpoint):
        return SETPOINT + msg.node, struct.pack("<h", msg.current_ma)
    if isinstance(msg, ConfigAck):  # before Config: it is a subclass
        return CONFIG_ACK + msg.node, struct.pack("<HH", msg.watchdog_ms, msg.heartbeat_ms)
    if isinstance(msg, Config):
        return CONFIG + msg.node, struct.pack("<HH", msg.watchdog_ms, msg.heartbeat_ms)
    if isinstance(msg, Heartbeat):
        data = struct.pack("<BBIB", msg.state, msg.faults, msg.uptime_ms, msg.protocol_version)
        return HEARTBEAT + msg.node, data
    raise TypeError(f"not a wheel-board message: {msg!r}")


def encode_nmt(command: Command, node: int = 0) -> RawFrame:
    return encode(NmtCommand(command, node))


def encode_sync(cycle: int) -> RawFrame:
    return encode(Sync(cycle))


def encode_status(node: int, faults: Fault, raised: Fault, supply_mv: int) -> RawFrame:
    return encode(Status(node, faults, raised, supply_mv))


def encode_encoder_state(node: int, count: int, velocity_cps: int, cycle: int) -> RawFrame:
    return encode(EncoderState(node, count, velocity_cps, cycle))


def encode_drive_state(node: int, current_ma: int, flags: StatusFlag, cycle: int, latched_us: int) -> RawFrame:
    return encode(DriveState(node, current_ma, flags, cycle, latched_us))


def encode_setpoint(node: int, current_ma: int) -> RawFrame:
    return encode(Setpoint(node, current_ma))


def encode_config(node: int, watchdog_ms: int, heartbeat_ms: int) -> RawFrame:
    return encode(Config(node, watchdog_ms, heartbeat_ms))


def encode_config_ack(node: int, watchdog_ms: int, heartbeat_ms: int) -> RawFrame:
    return encode(ConfigAck(node, watchdog_ms, heartbeat_ms))


def encode_heartbeat(node: int, state: BoardState, faults: Fault, uptime_ms: int,
                     protocol_version: int = PROTOCOL_VERSION) -> RawFrame:
    return encode(Heartbeat(node, state, faults, uptime_ms, protocol_version))


# --- decoding ----------------------------------------------------------------------------


class Kind(Enum):
    """A frame kind: its identifier base and its exact length. SYNC and STATUS share 0x080."""

    NMT = (NMT, 2)
    SYNC = (SYNC, 1)
    STATUS = (STATUS, 4)
    ENCODER = (ENCODER, 8)
    SETPOINT = (SETPOINT, 2)
    DRIVE = (DRIVE, 6)
    CONFIG_ACK = (CONFIG_ACK, 4)
    CONFIG = (CONFIG, 4)
    HEARTBEAT = (HEARTBEAT, 7)

    @property
    def length(self) -> int:
        return self.value[1]


_PER_NODE = {k.value[0]: k for k in Kind if k not in (Kind.NMT, Kind.SYNC)}


def frame_kind(arbitration_id: int) -> tuple[Kind, int] | None:
    """(kind, node) when the identifier is one of this protocol's, else None."""
    if not isinstance(arbitration_id, int) or not 0 <= arbitration_id <= MAX_STANDARD_ID:
        return None
    function, node = arbitration_id & FUNCTION_MASK, arbitration_id & NODE_MASK
    if node == 0:
        return {NMT: (Kind.NMT, 0), SYNC: (Kind.SYNC, 0)}.get(function)
    kind = _PER_NODE.get(function)
    return None if kind is None else (kind, node)


def _build(kind: Kind, node: int, data: bytes) -> Message:
    if kind is Kind.NMT:
        command, target = data
        if command not in Command._value2member_map_:
            raise ValueError(f"unknown NMT command 0x{command:02X}")
        return NmtCommand(Command(command), target)
    if kind is Kind.SYNC:
        return Sync(data[0])
    if kind is Kind.STATUS:
        faults, raised, supply = struct.unpack("<BBH", data)
        return Status(node, Fault(faults), Fault(raised), supply)
    if kind is Kind.ENCODER:
        (count,) = struct.unpack_from("<I", data)
        return EncoderState(node, count, int.from_bytes(data[4:7], "little", signed=True), data[7])
    if kind is Kind.DRIVE:
        current, flags, cycle, latched_us = struct.unpack("<hBBH", data)
        return DriveState(node, current, StatusFlag(flags), cycle, latched_us)
    if kind is Kind.SETPOINT:
        return Setpoint(node, struct.unpack("<h", data)[0])
    if kind in (Kind.CONFIG, Kind.CONFIG_ACK):
        watchdog, heartbeat = struct.unpack("<HH", data)
        return (Config if kind is Kind.CONFIG else ConfigAck)(node, watchdog, heartbeat)
    state, faults, uptime, version = struct.unpack("<BBIB", data)
    if state not in BoardState._value2member_map_:
        raise ValueError(f"unknown board state {state}")
    return Heartbeat(node, BoardState(state), Fault(faults), uptime, version)


def decode(arbitration_id: int, data: bytes | bytearray | memoryview) -> Message:
    """The message in a standard data frame.

    :raises UnknownFrame: the identifier is not this protocol's.
    :raises MalformedFrame: the payload is not a valid frame of its kind.
    """
    data = bytes(data)
    found = frame_kind(arbitration_id)
    if found is None:
        raise UnknownFrame("not a wheel-board identifier", arbitration_id, data)
    kind, node = found
    if len(data) != kind.length:
        raise MalformedFrame(f"{kind.name} needs exactly {kind.length} data bytes, got {len(data)}",
                             arbitration_id, data)
    try:
        return _build(kind, node, data)
    except ValueError as e:  # a field out of range: reserved bits, codes, a zero watchdog
        raise MalformedFrame(str(e), arbitration_id, data) from None
