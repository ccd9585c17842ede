"""The MX-64 control tables as data (ROBOTIS e-manual "MX-64(2.0)" and "MX-64T/R/AT/AR").

Two firmwares, two tables: model 311 speaks Protocol 2.0, model 310 speaks Protocol 1.0.
Each item carries what the firmware checks on a write: who may write it, which area it
lives in (EEPROM items are locked while torque is on, P2; or by Lock, P1), its valid range,
and any limit that another item imposes on it (Goal Current by Current Limit, ...).

Values marked "-" in the e-manual have no fixed initial value. Where the firmware must
start them from something, `initial_from` names the item they copy at boot (Torque Limit
from Max Torque is documented; Goal PWM from PWM Limit and Goal Position from Present
Position are this emulator's choice, so that position mode is not born with a zero output
limit or a jump). The firmware versions (44 for P2, 41 for P1) are plausible choices, not
read from a device: FW42+ is needed for Clear and for the broadcast Factory Reset guard,
FW40+ for Realtime Tick.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, IntEnum
from functools import cached_property
from types import MappingProxyType

from mobets.drivers.dynamixel.baud import (  # the e-manual's codes, defined once with the drivers
    BAUD_TOLERANCE as BAUD_TOLERANCE,
    P1_BAUD_EXTRA as P1_BAUD_EXTRA,
    P2_BAUD as P2_BAUD,
    baud_bps as baud_bps,
    baud_code as baud_code,
    baud_matches as baud_matches,
)


class Access(Enum):
    R = "R"
    RW = "RW"


class Area(Enum):
    EEPROM = "EEPROM"
    RAM = "RAM"


class Encoding(Enum):
    UNSIGNED = "unsigned"
    SIGNED = "signed"  # two's complement over the item's size
    SIGN_MAGNITUDE = "sign-magnitude"  # P1: bits 0-9 magnitude, bit 10 set = CW (negative)


class OperatingMode(IntEnum):
    """P2 Operating Mode(11) values; P1 modes are derived to the same numbers."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


def p1_operating_mode(torque_ctrl_mode: int, cw_angle_limit: int, ccw_angle_limit: int) -> OperatingMode:
    """P1 has no Operating Mode item: torque mode, then the angle limits, decide."""
    if torque_ctrl_mode == 1:
        return OperatingMode.CURRENT
    if cw_angle_limit == ccw_angle_limit == 0:
        return OperatingMode.VELOCITY  # wheel mode
    if cw_angle_limit == ccw_angle_limit == 4095:
        return OperatingMode.EXTENDED_POSITION  # multi-turn mode
    return OperatingMode.POSITION  # joint mode


class LimitKind(Enum):
    LIMIT = "limit"  # P2 Data Limit Error (6) / P1 Range Error bit
    ANGLE = "angle"  # P1 Angle Limit Error bit (0x02)


@dataclass(frozen=True)
class Bound:
    """A limit on an item's value taken from another item of the same table."""

    item: str
    side: str  # "max": value <= limit; "min": value >= limit; "abs": |value| <= limit
    modes: frozenset[int] | None = None  # only in these operating modes
    kind: LimitKind = LimitKind.LIMIT


@dataclass(frozen=True)
class Item:
    address: int
    size: int
    name: str
    access: Access
    area: Area
    initial: int = 0
    minimum: int | None = None  # on the decoded value; None = any value the size holds
    maximum: int | None = None
    encoding: Encoding = Encoding.UNSIGNED
    allowed: frozenset[int] | None = None  # a set of valid values instead of a range
    bounds: tuple[Bound, ...] = ()
    initial_from: str | None = None

    # Cached (in the instance's __dict__, which a frozen dataclass leaves writable): every
    # register access of the emulated servos slices memory by it.
    @cached_property
    def end(self) -> int:
        return self.address + self.size

    @cached_property
    def representable(self) -> tuple[int, int]:
        """The lowest and highest value the item's bytes hold as two's complement (signed)
        or plain binary (anything else): where a sensor value saturates."""
        bits = 8 * self.size
        if self.encoding is Encoding.SIGNED:
            return -(1 << bits - 1), (1 << bits - 1) - 1
        return 0, (1 << bits) - 1

    def decode(self, raw: int) -> int | None:
        """The value of raw little-endian item bytes; None if raw is no valid encoding."""
        if self.encoding is Encoding.SIGNED:
            bits = 8 * self.size
            return raw - (1 << bits) if raw & (1 << (bits - 1)) else raw
        if self.encoding is Encoding.SIGN_MAGNITUDE:
            if raw > 0x7FF:
                return None
            return -(raw & 0x3FF) if raw & 0x400 else raw
        return raw

    def encode(self, value: int) -> int:
        if self.encoding is Encoding.SIGN_MAGNITUDE:
            magnitude = min(abs(value), 0x3FF)
            return magnitude | (0x400 if value < 0 else 0)
        return value & ((1 << (8 * self.size)) - 1)

    def in_range(self, value: int) -> bool:
        if self.allowed is not None:
            return value in self.allowed
        lo = self.minimum if self.minimum is not None else -(1 << 62)
        hi = self.maximum if self.maximum is not None else 1 << 62
        return lo <= value <= hi


@dataclass(frozen=True)
class ControlTable:
    model_number: int
    protocol: int
    items: tuple[Item, ...]
    torque_enable: str  # the items whose addresses differ between the firmwares
    registered: str
    shutdown: str
    # Indirect Data address -> address of the Indirect Address item that points it elsewhere.
    indirect: dict[int, int] = field(default_factory=dict)
    _by_name: dict[str, Item] = field(init=False, repr=False, compare=False)
    _by_byte: dict[int, Item] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        by_name = {it.name: it for it in self.items}
        by_byte = {a: it for it in self.items for a in range(it.address, it.end)}
        if len(by_name) != len(self.items) or len(by_byte) != sum(it.size for it in self.items):
            raise ValueError("control table items overlap or share a name")
        object.__setattr__(self, "_by_name", by_name)
        object.__setattr__(self, "_by_byte", by_byte)

    @cached_property
    def end(self) -> int:
        """One past the last defined address: reads beyond it are Access Errors. Cached:
        every read and write checks it, and the items never change."""
        return max(it.end for it in self.items)

    @cached_property
    def indirect_span(self) -> tuple[int, int]:
        """[first, last + 1) of the Indirect Data bytes; (0, 0) when there are none. A read
        outside it is plain memory, without resolving byte by byte."""
        if not self.indirect:
            return 0, 0
        return min(self.indirect), max(self.indirect) + 1

    @cached_property
    def named(self) -> MappingProxyType[str, Item]:
        """The items by name, for lookups in the devices' hot paths (no method call)."""
        return MappingProxyType(self._by_name)

    @cached_property
    def byte_items(self) -> MappingProxyType[int, Item]:
        """The item holding each defined byte, as `at` gives it, for the devices' hot paths."""
        return MappingProxyType(self._by_byte)

    def __getitem__(self, name: str) -> Item:
        return self._by_name[name]

    def at(self, address: int) -> Item | None:
        """The item holding byte `address`, or None for a reserved/undefined address."""
        return self._by_byte.get(address)


R, RW, E, M = Access.R, Access.RW, Area.EEPROM, Area.RAM
S, SM = Encoding.SIGNED, Encoding.SIGN_MAGNITUDE
_POSITION_ONLY = frozenset({OperatingMode.POSITION})


def _p2_items() -> tuple[Item, ...]:
    items = [
        Item(0, 2, "Model Number", R, E, 311),
        Item(2, 4, "Model Information", R, E, 0),
        Item(6, 1, "Firmware Version", R, E, 44),
        Item(7, 1, "ID", RW, E, 1, 0, 252),
        Item(8, 1, "Baud Rate", RW, E, 1, 0, 7),
        Item(9, 1, "Return Delay Time", RW, E, 250, 0, 254),
        # Drive Mode: bit 0 reverse, bit 2 time-based profile; other bits reserved.
        Item(10, 1, "Drive Mode", RW, E, 0, allowed=frozenset({0, 1, 4, 5})),
        Item(11, 1, "Operating Mode", RW, E, 3, allowed=frozenset(int(m) for m in OperatingMode)),
        Item(12, 1, "Secondary ID", RW, E, 255, 0, 255),
        Item(13, 1, "Protocol Type", RW, E, 2, allowed=frozenset({1, 2})),
        Item(20, 4, "Homing Offset", RW, E, 0, -1_044_479, 1_044_479, S),
        Item(24, 4, "Moving Threshold", RW, E, 10, 0, 1023),
        Item(31, 1, "Temperature Limit", RW, E, 80, 0, 100),
        Item(32, 2, "Max Voltage Limit", RW, E, 160, 95, 160),
        Item(34, 2, "Min Voltage Limit", RW, E, 95, 95, 160),
        Item(36, 2, "PWM Limit", RW, E, 885, 0, 885),
        Item(38, 2, "Current Limit", RW, E, 1941, 0, 1941),
        Item(40, 4, "Acceleration Limit", RW, E, 32767, 0, 32767),
        Item(44, 4, "Velocity Limit", RW, E, 435, 0, 1023),
        Item(48, 4, "Max Position Limit", RW, E, 4095, 0, 4095),
        Item(52, 4, "Min Position Limit", RW, E, 0, 0, 4095),
        Item(63, 1, "Shutdown", RW, E, 52, 0, 255),
        Item(64, 1, "Torque Enable", RW, M, 0, 0, 1),
        Item(65, 1, "LED", RW, M, 0, 0, 1),
        Item(68, 1, "Status Return Level", RW, M, 2, 0, 2),
        Item(69, 1, "Registered Instruction", R, M, 0),
        Item(70, 1, "Hardware Error Status", R, M, 0),
        Item(76, 2, "Velocity I Gain", RW, M, 1920, 0, 16383),
        Item(78, 2, "Velocity P Gain", RW, M, 100, 0, 16383),
        Item(80, 2, "Position D Gain", RW, M, 0, 0, 16383),
        Item(82, 2, "Position I Gain", RW, M, 0, 0, 16383),
        Item(84, 2, "Position P Gain", RW, M, 850, 0, 16383),
        Item(88, 2, "Feedforward 2nd Gain", RW, M, 0, 0, 16383),
        Item(90, 2, "Feedforward 1st Gain", RW, M, 0, 0, 16383),
        Item(98, 1, "Bus Watchdog", RW, M, 0, 0, 127, S),  # 20 ms units; -1 (set by the servo): tripped
        Item(100, 2, "Goal PWM", RW, M, 0, -885, 885, S, bounds=(Bound("PWM Limit", "abs"),),
             initial_from="PWM Limit"),
        Item(102, 2, "Goal Current", RW, M, 0, -1941, 1941, S, bounds=(Bound("Current Limit", "abs"),)),
        Item(104, 4, "Goal Velocity", RW, M, 0, -1023, 1023, S, bounds=(Bound("Velocity Limit", "abs"),)),
        Item(108, 4, "Profile Acceleration", RW, M, 0, 0, 32767, bounds=(Bound("Acceleration Limit", "max"),)),
        Item(112, 4, "Profile Velocity", RW, M, 0, 0, 32767),
        Item(116, 4, "Goal Position", RW, M, 0, -1_048_575, 1_048_575, S,
             bounds=(Bound("Max Position Limit", "max", _POSITION_ONLY),
                     Bound("Min Position Limit", "min", _POSITION_ONLY)),
             initial_from="Present Position"),
        Item(120, 2, "Realtime Tick", R, M, 0),
        Item(122, 1, "Moving", R, M, 0),
        Item(123, 1, "Moving Status", R, M, 0),
        Item(124, 2, "Present PWM", R, M, 0, encoding=S),
        Item(126, 2, "Present Current", R, M, 0, encoding=S),
        Item(128, 4, "Present Velocity", R, M, 0, encoding=S),
        Item(132, 4, "Present Position", R, M, 0, encoding=S),
        Item(136, 4, "Velocity Trajectory", R, M, 0, encoding=S),
        Item(140, 4, "Position Trajectory", R, M, 0, encoding=S),
        Item(144, 2, "Present Input Voltage", R, M, 0),
        Item(146, 1, "Present Temperature", R, M, 0),
    ]
    # Indirect Address n points Indirect Data n at any item from Torque Enable up.
    for first, (addr0, data0) in ((1, (168, 224)), (29, (578, 634))):
        for i in range(28):
            items.append(Item(addr0 + 2 * i, 2, f"Indirect Address {first + i}", RW, M, data0 + i, 64, 661))
            items.append(Item(data0 + i, 1, f"Indirect Data {first + i}", RW, M, 0, 0, 255))
    return tuple(sorted(items, key=lambda it: it.address))


def _p1_items() -> tuple[Item, ...]:
    return (
        Item(0, 2, "Model Number", R, E, 310),
        Item(2, 1, "Firmware Version", R, E, 41),
        Item(3, 1, "ID", RW, E, 1, 0, 253),
        Item(4, 1, "Baud Rate", RW, E, 34, 0, 254),
        Item(5, 1, "Return Delay Time", RW, E, 250, 0, 254),
        Item(6, 2, "CW Angle Limit", RW, E, 0, 0, 4095),
        Item(8, 2, "CCW Angle Limit", RW, E, 4095, 0, 4095),
        Item(11, 1, "Temperature Limit", RW, E, 80, 0, 99),
        Item(12, 1, "Min Voltage Limit", RW, E, 60, 50, 250),
        Item(13, 1, "Max Voltage Limit", RW, E, 240, 50, 250),
        Item(14, 2, "Max Torque", RW, E, 1023, 0, 1023),
        Item(16, 1, "Status Return Level", RW, E, 2, 0, 2),
        Item(17, 1, "Alarm LED", RW, E, 36, 0, 127),
        Item(18, 1, "Shutdown", RW, E, 36, 0, 127),
        Item(20, 2, "Multi Turn Offset", RW, E, 0, -24576, 24576, S),
        Item(22, 1, "Resolution Divider", RW, E, 1, 1, 4),
        Item(24, 1, "Torque Enable", RW, M, 0, 0, 1),
        Item(25, 1, "LED", RW, M, 0, 0, 1),
        Item(26, 1, "D Gain", RW, M, 0, 0, 254),
        Item(27, 1, "I Gain", RW, M, 0, 0, 254),
        Item(28, 1, "P Gain", RW, M, 32, 0, 254),
        Item(30, 2, "Goal Position", RW, M, 0, -28672, 28672, S,
             bounds=(Bound("CCW Angle Limit", "max", _POSITION_ONLY, LimitKind.ANGLE),
                     Bound("CW Angle Limit", "min", _POSITION_ONLY, LimitKind.ANGLE)),
             initial_from="Present Position"),
        Item(32, 2, "Moving Speed", RW, M, 0, 0, 2047),
        Item(34, 2, "Torque Limit", RW, M, 1023, 0, 1023, initial_from="Max Torque"),
        Item(36, 2, "Present Position", R, M, 0, encoding=S),
        Item(38, 2, "Present Speed", R, M, 0, encoding=SM),
        Item(40, 2, "Present Load", R, M, 0, encoding=SM),
        Item(42, 1, "Present Voltage", R, M, 0),
        Item(43, 1, "Present Temperature", R, M, 0),
        Item(44, 1, "Registered", R, M, 0),
        Item(46, 1, "Moving", R, M, 0),
        Item(47, 1, "Lock", RW, M, 0, 0, 1),
        Item(48, 2, "Punch", RW, M, 0, 0, 1023),
        Item(50, 2, "Realtime Tick", R, M, 0),
        # The e-manual lists 0, but its own text says 2048 means "no current": boot at 2048.
        Item(68, 2, "Current", RW, M, 2048, 0, 4095),
        Item(70, 1, "Torque Ctrl Mode Enable", RW, M, 0, 0, 1),
        Item(71, 2, "Goal Torque", RW, M, 0, -1023, 1023, SM, bounds=(Bound("Torque Limit", "abs"),)),
        Item(73, 1, "Goal Acceleration", RW, M, 0, 0, 254),
    )


def _p2_indirect() -> dict[int, int]:
    return {data0 + i: addr0 + 2 * i for addr0, data0 in ((168, 224), (578, 634)) for i in range(28)}


MX64_P2 = ControlTable(311, 2, _p2_items(), "Torque Enable", "Registered Instruction", "Shutdown",
                       _p2_indirect())
MX64_P1 = ControlTable(310, 1, _p1_items(), "Torque Enable", "Registered", "Shutdown")

def table_for(protocol: int) -> ControlTable:
    if protocol not in (1, 2):
        raise ValueError(f"protocol must be 1 or 2, not {protocol}")
    return MX64_P2 if protocol == 2 else MX64_P1
