"""The MX-64 control tables as the host driver sees them: data, no I/O.

Two firmwares, two tables (docs/protocol-facts.md §3): model 311, MX-64(2.0), speaks
Protocol 2.0; model 310, the stock MX-64T/AT, speaks Protocol 1.0. Only the items the
driver touches are listed, each as a frozen `Register(name, address, size, ...)`, and a
table maps name -> register and address -> name (lerobot's `{name: (address, size)}`
with the reverse map beside it). Names are the e-manual's, so a register can be looked
up in the manual, and in firmware_mock's independent table, by the same string.

The error bytes are here too: what the P2 status ERR byte, the P2 Hardware Error Status
register and the P1 status error bits mean.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum, IntFlag
from types import MappingProxyType

from mobets.drivers.protocol import dxl1


class Encoding(Enum):
    UNSIGNED = "unsigned"
    SIGNED = "signed"  # two's complement over the register's size
    SIGN_MAGNITUDE = "sign-magnitude"  # P1: bits 0-9 magnitude, bit 10 set = CW (negative)


class Area(Enum):
    EEPROM = "EEPROM"  # kept over power-off; P2 refuses writes while torque is on
    RAM = "RAM"  # back to its initial value at power-on and at reboot


@dataclass(frozen=True)
class Register:
    name: str
    address: int
    size: int
    area: Area
    writable: bool = False
    encoding: Encoding = Encoding.UNSIGNED

    @property
    def end(self) -> int:
        return self.address + self.size

    def as_pair(self) -> tuple[int, int]:
        return self.address, self.size


@dataclass(frozen=True)
class ControlTable:
    model_number: int
    protocol: int
    model_name: str
    registers: tuple[Register, ...]
    by_name: Mapping[str, Register] = field(init=False, repr=False, compare=False)
    name_at: Mapping[int, str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        by_name = {r.name: r for r in self.registers}
        covered = [a for r in self.registers for a in range(r.address, r.end)]
        if len(by_name) != len(self.registers) or len(set(covered)) != len(covered):
            raise ValueError(f"{self.model_name}: registers share a name or overlap")
        object.__setattr__(self, "by_name", MappingProxyType(by_name))
        object.__setattr__(self, "name_at", MappingProxyType({r.address: r.name for r in self.registers}))

    def __getitem__(self, name: str) -> Register:
        return self.by_name[name]

    def __contains__(self, name: object) -> bool:
        return name in self.by_name

    def as_pairs(self) -> dict[str, tuple[int, int]]:
        """{name: (address, size)}, the shape lerobot's tables have."""
        return {r.name: r.as_pair() for r in self.registers}

    def span(self, names: Iterable[str]) -> tuple[int, int]:
        """(start, length) of one contiguous block holding exactly these registers."""
        regs = sorted((self[n] for n in names), key=lambda r: r.address)
        for a, b in zip(regs, regs[1:]):
            if a.end != b.address:
                raise ValueError(f"{a.name} and {b.name} are not adjacent in {self.model_name}")
        return regs[0].address, regs[-1].end - regs[0].address


E, M = Area.EEPROM, Area.RAM
S, SM = Encoding.SIGNED, Encoding.SIGN_MAGNITUDE

MX64_P2 = ControlTable(311, 2, "MX-64(2.0)", (
    Register("Model Number", 0, 2, E),
    Register("Firmware Version", 6, 1, E),
    Register("ID", 7, 1, E, True),
    Register("Baud Rate", 8, 1, E, True),
    Register("Return Delay Time", 9, 1, E, True),  # 2 us per unit
    Register("Operating Mode", 11, 1, E, True),
    Register("Homing Offset", 20, 4, E, True, S),  # added to what Present Position reports
    Register("Temperature Limit", 31, 1, E, True),  # 1 degC: above it, Overheating Error
    Register("Max Voltage Limit", 32, 2, E, True),  # 0.1 V: outside the two, Input Voltage Error
    Register("Min Voltage Limit", 34, 2, E, True),
    Register("Current Limit", 38, 2, E, True),  # 3.36 mA
    Register("Velocity Limit", 44, 4, E, True),  # 0.229 rpm
    Register("Torque Enable", 64, 1, M, True),
    Register("Status Return Level", 68, 1, M, True),
    Register("Hardware Error Status", 70, 1, M),
    Register("Bus Watchdog", 98, 1, M, True, S),  # 20 ms; -1: it tripped (0 clears it)
    Register("Goal Current", 102, 2, M, True, S),  # 3.36 mA
    Register("Present Current", 126, 2, M, False, S),  # 3.36 mA
    Register("Present Velocity", 128, 4, M, False, S),  # 0.229 rpm
    Register("Present Position", 132, 4, M, False, S),  # 4096 per revolution
    Register("Present Input Voltage", 144, 2, M),  # 0.1 V
    Register("Present Temperature", 146, 1, M),  # 1 degC
))

MX64_P1 = ControlTable(310, 1, "MX-64T/AT (Protocol 1.0)", (
    Register("Model Number", 0, 2, E),
    Register("Firmware Version", 2, 1, E),
    Register("ID", 3, 1, E, True),
    Register("Baud Rate", 4, 1, E, True),
    Register("Return Delay Time", 5, 1, E, True),
    Register("CW Angle Limit", 6, 2, E, True),
    Register("CCW Angle Limit", 8, 2, E, True),
    Register("Temperature Limit", 11, 1, E, True),  # 1 degC ("Highest Limit Temperature")
    Register("Min Voltage Limit", 12, 1, E, True),  # 0.1 V ("Lowest Limit Voltage")
    Register("Max Voltage Limit", 13, 1, E, True),  # 0.1 V ("Highest Limit Voltage")
    Register("Max Torque", 14, 2, E, True),  # 0.1 %; Torque Limit starts from it at power-on
    Register("Status Return Level", 16, 1, E, True),  # EEPROM on this firmware, RAM on P2
    Register("Torque Enable", 24, 1, M, True),
    Register("Torque Limit", 34, 2, M, True),  # 0.1 %; a shutdown sets it to 0
    Register("Present Position", 36, 2, M, False, S),  # 0..4095 in torque mode; multi-turn is signed
    Register("Present Speed", 38, 2, M, False, SM),  # 0.114 rpm
    Register("Present Load", 40, 2, M, False, SM),  # 0.1 % of max torque, an estimate
    Register("Present Voltage", 42, 1, M),  # 0.1 V
    Register("Present Temperature", 43, 1, M),
    Register("Current", 68, 2, M, True),  # I = 4.5 mA x (value - 2048)
    Register("Torque Ctrl Mode Enable", 70, 1, M, True),
    Register("Goal Torque", 71, 2, M, True, SM),  # 4.5 mA; magnitude at most Torque Limit
))

TABLES: Mapping[int, ControlTable] = MappingProxyType({2: MX64_P2, 1: MX64_P1})
MODEL_NUMBER: Mapping[int, int] = MappingProxyType({2: MX64_P2.model_number, 1: MX64_P1.model_number})

# For naming what answered instead of an MX-64 (ROBOTIS model numbers).
KNOWN_MODELS: Mapping[int, str] = MappingProxyType({
    12: "AX-12A", 18: "AX-18A", 29: "MX-28 (Protocol 1.0)", 30: "MX-28(2.0)",
    310: "MX-64 (Protocol 1.0)", 311: "MX-64(2.0)", 320: "MX-106 (Protocol 1.0)", 321: "MX-106(2.0)",
    350: "XL-320", 1020: "XM430-W350", 1030: "XM430-W210", 1060: "XL430-W250",
})

P2_OPERATING_MODE_CURRENT = 0
# Operating Mode(11) of the MX-64(2.0), by name (e-manual).
P2_OPERATING_MODES: Mapping[str, int] = MappingProxyType({
    "current": P2_OPERATING_MODE_CURRENT, "velocity": 1, "position": 3, "extended-position": 4,
    "current-position": 5, "pwm": 16})
STATUS_RETURN_ALL = 2  # every instruction is answered


def table_for(protocol: int) -> ControlTable:
    try:
        return TABLES[protocol]
    except KeyError:
        raise ValueError(f"protocol must be 1 or 2, not {protocol}") from None


def model_name(number: int) -> str:
    return KNOWN_MODELS.get(number, f"an unknown model {number}")


# --- error bytes ----------------------------------------------------------------------------

P2_ALERT = 0x80  # ERR bit 7: details in Hardware Error Status(70)
P2_ERROR_NUMBER_MASK = 0x7F

# P2 ERR bits 0-6 hold one error number: (name, what it means to this driver).
P2_ERROR_NUMBERS: Mapping[int, tuple[str, str]] = MappingProxyType({
    1: ("Result Fail", "the servo could not carry out the instruction"),
    2: ("Instruction Error", "undefined instruction, or Action with nothing registered"),
    3: ("CRC Error", "the servo received a corrupted packet"),
    4: ("Data Range Error", "the value is outside the register's range"),
    5: ("Data Length Error", "the data is shorter than the register"),
    6: ("Data Limit Error", "the value exceeds a limit set in another register"),
    7: ("Access Error", "read-only or undefined address, or an EEPROM write while torque is on"),
})
P2_CRC_ERROR = 3


class HardwareError(IntFlag):
    """P2 Hardware Error Status(70) bits. The P1 status error bits for the same three
    conditions (input voltage, overheating, overload) sit at the same positions."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


# P1 status packet error bits: the codec's, under the driver's name.
P1StatusError = dxl1.ErrorBit


P1_HARDWARE_BITS = P1StatusError.INPUT_VOLTAGE | P1StatusError.OVERHEATING | P1StatusError.OVERLOAD

# What each condition is, and what a person does about it.
HARDWARE_ERROR_TEXT: Mapping[HardwareError, tuple[str, str]] = MappingProxyType({
    HardwareError.INPUT_VOLTAGE: ("input voltage error", "check the supply against the Min/Max Voltage Limit"),
    HardwareError.OVERHEATING: ("overheating", "let the servo cool below its Temperature Limit and lower the load"),
    HardwareError.MOTOR_ENCODER: ("motor encoder error",
                                  "the encoder is faulty; power-cycle, then replace the servo if it stays"),
    HardwareError.ELECTRICAL_SHOCK: ("electrical shock error", "check the wiring for a short; power-cycle the servo"),
    HardwareError.OVERLOAD: ("overload",
                             "the load exceeded what the servo can hold; remove it or lower the commanded torque"),
})

P1_ERROR_TEXT: Mapping[P1StatusError, str] = MappingProxyType({
    P1StatusError.INPUT_VOLTAGE: "input voltage error",
    P1StatusError.ANGLE_LIMIT: "angle limit error",
    P1StatusError.OVERHEATING: "overheating",
    P1StatusError.RANGE: "range error (a value out of range, or refused)",
    P1StatusError.CHECKSUM: "checksum error (the servo received a corrupted packet)",
    P1StatusError.OVERLOAD: "overload",
    P1StatusError.INSTRUCTION: "instruction error",
})


def hardware_names(bits: int) -> list[str]:
    return [HARDWARE_ERROR_TEXT[f][0] for f in HardwareError if bits & f]


def p1_error_names(bits: int) -> list[str]:
    return [P1_ERROR_TEXT[f] for f in P1StatusError if bits & f]
