"""Every MX-64 unit conversion, as pure functions (no I/O, no state).

Register values are integers in the servo's units; the controller works in the joint's
rad, rad/s and N m. Between them sit two things this module keeps apart:

- the encoding of a register's bytes (two's complement on P2, sign-magnitude on P1);
- the joint's calibration (`Joint`): the servo's count at joint angle 0, whether the
  servo counts the joint's way, and the gear ratio from servo to joint.

Units (docs/protocol-facts.md §3): position 4096 counts per servo revolution; velocity
0.229 rpm (P2) or 0.114 rpm (P1); current 3.36 mA (P2 Present/Goal Current) or 4.5 mA
(P1 Goal Torque, and Current(68) = 2048 + I / 4.5 mA); P1 Present Load 0.1 % of the
servo's maximum torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mobets.drivers.dynamixel.tables import Encoding, Register

TWO_PI = 2.0 * math.pi
RPM_TO_RAD_S = TWO_PI / 60.0

P2_VELOCITY_UNIT_RPM = 0.229
P1_VELOCITY_UNIT_RPM = 0.114
P2_CURRENT_UNIT_A = 3.36e-3
P1_CURRENT_UNIT_A = 4.5e-3
P1_CURRENT_ZERO = 2048  # Current(68) at zero current
P1_LOAD_UNIT = 1e-3  # Present Load: fraction of maximum torque per unit

SIGN_MAGNITUDE_MAX = 0x3FF
_SIGN_BIT = 0x400


@dataclass(frozen=True)
class Joint:
    """How one joint's angle maps onto its servo's counts.

    zero_count: the count Present Position reports at joint angle 0 (Homing Offset
    included, since the servo adds it before reporting). direction: +1 if the servo's
    positive direction is the joint's. gear_ratio: servo turns per joint turn.
    """

    zero_count: int = 2048
    direction: int = 1
    gear_ratio: float = 1.0
    counts_per_rev: int = 4096

    def __post_init__(self) -> None:
        if self.direction not in (-1, 1):
            raise ValueError(f"direction must be +1 or -1, not {self.direction}")
        if not (math.isfinite(self.gear_ratio) and self.gear_ratio > 0):
            raise ValueError(f"gear_ratio must be a positive number, not {self.gear_ratio}")
        if self.counts_per_rev <= 0:
            raise ValueError(f"counts_per_rev must be positive, not {self.counts_per_rev}")

    @property
    def rad_per_count(self) -> float:
        """Joint radians per servo count."""
        return TWO_PI / (self.counts_per_rev * self.gear_ratio)


# --- register encodings ----------------------------------------------------------------------


def to_signed(raw: int, bits: int) -> int:
    raw &= (1 << bits) - 1
    return raw - (1 << bits) if raw & (1 << (bits - 1)) else raw


def to_unsigned(value: int, bits: int) -> int:
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ValueError(f"{value} does not fit in {bits} bits")
    return value & ((1 << bits) - 1)


def sign_magnitude_decode(raw: int) -> int:
    """P1 bits 0-9 magnitude, bit 10 set = CW, which the driver takes as negative."""
    if not 0 <= raw <= 0x7FF:
        raise ValueError(f"{raw:#x} is not a P1 sign-magnitude value (0..0x7FF)")
    magnitude = raw & SIGN_MAGNITUDE_MAX
    return -magnitude if raw & _SIGN_BIT else magnitude


def sign_magnitude_encode(value: int) -> int:
    if abs(value) > SIGN_MAGNITUDE_MAX:
        raise ValueError(f"|{value}| exceeds the P1 magnitude limit {SIGN_MAGNITUDE_MAX}")
    return abs(value) | (_SIGN_BIT if value < 0 else 0)


def decode(register: Register, raw: int) -> int:
    """The value of a register from its little-endian raw integer."""
    if register.encoding is Encoding.SIGNED:
        return to_signed(raw, 8 * register.size)
    if register.encoding is Encoding.SIGN_MAGNITUDE:
        return sign_magnitude_decode(raw)
    return raw


def encode(register: Register, value: int) -> int:
    """The raw (unsigned) integer to write so that the register holds value."""
    if register.encoding is Encoding.SIGN_MAGNITUDE:
        return sign_magnitude_encode(value)
    if register.encoding is Encoding.UNSIGNED and value < 0:
        raise ValueError(f"{register.name} is unsigned; {value} cannot be written")
    return to_unsigned(value, 8 * register.size)


def decode_bytes(register: Register, data: bytes, offset: int = 0) -> int:
    """The register's value from a block of bytes read starting `offset` before it."""
    chunk = data[offset : offset + register.size]
    if len(chunk) != register.size:
        raise ValueError(f"{register.name}: {len(chunk)} bytes, needs {register.size}")
    return decode(register, int.from_bytes(chunk, "little"))


def encode_bytes(register: Register, value: int) -> bytes:
    return encode(register, value).to_bytes(register.size, "little")


# --- position --------------------------------------------------------------------------------


def counts_to_rad(counts: int, joint: Joint, *, wrap: bool = False) -> float:
    """Joint angle of a Present Position. wrap: the count is known only modulo one servo
    turn (P1 reports 0..4095), so the offset from zero is taken within half a turn."""
    offset = counts - joint.zero_count
    if wrap:
        half = joint.counts_per_rev // 2
        offset = (offset + half) % joint.counts_per_rev - half
    return joint.direction * offset * joint.rad_per_count


def rad_to_counts(angle_rad: float, joint: Joint) -> int:
    return joint.zero_count + joint.direction * round(angle_rad / joint.rad_per_count)


# --- velocity --------------------------------------------------------------------------------


def velocity_to_rad_s(units: int, joint: Joint, unit_rpm: float = P2_VELOCITY_UNIT_RPM) -> float:
    return joint.direction * units * unit_rpm * RPM_TO_RAD_S / joint.gear_ratio


def rad_s_to_velocity(omega_rad_s: float, joint: Joint, unit_rpm: float = P2_VELOCITY_UNIT_RPM) -> int:
    return round(joint.direction * omega_rad_s * joint.gear_ratio / (unit_rpm * RPM_TO_RAD_S))


# --- current and torque ----------------------------------------------------------------------


def current_to_amps(units: int, unit_a: float = P2_CURRENT_UNIT_A) -> float:
    return units * unit_a


def amps_to_current(amps: float, unit_a: float = P2_CURRENT_UNIT_A) -> int:
    return round(amps / unit_a)


def p1_current_register_to_amps(raw: int) -> float:
    """P1 Current(68): I = 4.5 mA x (value - 2048)."""
    return (raw - P1_CURRENT_ZERO) * P1_CURRENT_UNIT_A


def amps_to_p1_current_register(amps: float) -> int:
    return P1_CURRENT_ZERO + round(amps / P1_CURRENT_UNIT_A)


def servo_amps_to_joint_nm(amps: float, joint: Joint, torque_constant_nm_per_a: float) -> float:
    """The torque constant is at the servo's output shaft; a gear after it multiplies."""
    return joint.direction * joint.gear_ratio * torque_constant_nm_per_a * amps


def joint_nm_to_servo_amps(torque_nm: float, joint: Joint, torque_constant_nm_per_a: float) -> float:
    return joint.direction * torque_nm / (joint.gear_ratio * torque_constant_nm_per_a)


def goal_units(torque_nm: float, joint: Joint, torque_constant_nm_per_a: float, unit_a: float,
               limit_units: int) -> int:
    """The signed current setpoint for a joint torque, in register units, within
    +-limit_units (a register that a setpoint beyond its limit would be refused by)."""
    if not math.isfinite(torque_nm):
        raise ValueError(f"torque must be finite, not {torque_nm}")
    if limit_units < 0:
        raise ValueError(f"limit_units must be >= 0, not {limit_units}")
    units = amps_to_current(joint_nm_to_servo_amps(torque_nm, joint, torque_constant_nm_per_a), unit_a)
    return max(-limit_units, min(limit_units, units))


def units_to_joint_nm(units: int, joint: Joint, torque_constant_nm_per_a: float, unit_a: float) -> float:
    return servo_amps_to_joint_nm(current_to_amps(units, unit_a), joint, torque_constant_nm_per_a)


def limit_units(current_limit_a: float, unit_a: float, register_limit: int | None = None) -> int:
    """The largest setpoint magnitude within a current limit and a register's own limit.
    Floored, so that the current sent never exceeds the configured limit."""
    units = math.floor(current_limit_a / unit_a + 1e-9)
    return units if register_limit is None else min(units, register_limit)


# --- P1 Present Load -------------------------------------------------------------------------


def load_to_fraction(load: int) -> float:
    """P1 Present Load (decoded, CCW positive) as a signed fraction of full-scale torque."""
    return load * P1_LOAD_UNIT


def fraction_to_load(fraction: float) -> int:
    """The decoded Present Load for a fraction of full scale, saturated as the field is."""
    return max(-SIGN_MAGNITUDE_MAX, min(SIGN_MAGNITUDE_MAX, round(fraction / P1_LOAD_UNIT)))


def load_to_joint_nm(load: int, joint: Joint, max_torque_nm: float) -> float:
    """Joint torque from P1 Present Load; max_torque_nm is the servo's full-scale torque."""
    return joint.direction * joint.gear_ratio * load_to_fraction(load) * max_torque_nm
