"""The host's MX-64 register tables, fault decoding and unit conversions (drivers.dynamixel
tables, errors and units): pure functions, checked against the e-manual's numbers and the
emulator's independently written tables, and by round trips (hypothesis).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mobets.drivers.dynamixel import units
from mobets.drivers.dynamixel.errors import ServoFault
from mobets.drivers.dynamixel.tables import (
    MX64_P1,
    MX64_P2,
    Encoding,
    HardwareError,
    table_for,
)
from mobets.drivers.dynamixel.units import Joint
from mobets.firmware_mock.dynamixel import control_table as mock_tables

KT, LIMIT_A = 1.46, 4.1  # the MX-64's torque constant (N m/A) and current limit (A) in configs/mobets.toml
RPM = 2 * math.pi / 60


@pytest.mark.parametrize("host, mock", [(MX64_P2, mock_tables.MX64_P2), (MX64_P1, mock_tables.MX64_P1)],
                         ids=["P2", "P1"])
def test_host_tables_agree_with_the_emulators_independent_table(host, mock):
    assert host.model_number == mock.model_number
    for reg in host.registers:
        item = mock[reg.name]
        assert (reg.address, reg.size) == (item.address, item.size), reg.name
        assert reg.writable == (item.access is mock_tables.Access.RW), reg.name
        assert reg.area.value == item.area.value, reg.name
        assert reg.encoding.value == item.encoding.value, reg.name


def test_tables_hold_the_e_manual_addresses():
    p2, p1 = table_for(2), table_for(1)
    assert p2.span(("Present Current", "Present Velocity", "Present Position")) == (126, 10)
    assert p1.span(("Present Position", "Present Speed", "Present Load")) == (36, 6)
    assert p2.as_pairs()["Goal Current"] == (102, 2) and p2.name_at[70] == "Hardware Error Status"
    assert p1.as_pairs()["Goal Torque"] == (71, 2) and p1["Goal Torque"].encoding is Encoding.SIGN_MAGNITUDE


def test_servo_faults_decode_both_firmwares():
    alert = ServoFault.from_status(2, 3, 3, 0x80, hardware_status=0x20)
    assert alert.alert and alert.error_number == 0 and alert.hardware == HardwareError.OVERLOAD
    assert "overload" in alert.describe() and "reboot(3)" in alert.describe()
    access = ServoFault.from_status(2, 1, 1, 0x07)
    assert "Access Error" in access.describe() and not access.alert
    p1 = ServoFault.from_status(1, 2, 2, 0x21)
    assert p1.hardware == HardwareError.OVERLOAD | HardwareError.INPUT_VOLTAGE and p1.error_bits == 0x21
    assert "angle limit" in ServoFault.from_status(1, 2, 2, 0x02).describe()


def test_units_known_values():
    centre = Joint()
    assert units.counts_to_rad(2048 + 1024, centre) == pytest.approx(math.pi / 2)
    assert units.velocity_to_rad_s(1, centre) == pytest.approx(0.02398, abs=1e-5)  # e-manual: 0.229 rpm
    assert units.velocity_to_rad_s(-1, Joint(direction=-1), units.P1_VELOCITY_UNIT_RPM) == pytest.approx(
        0.114 * RPM)
    assert units.p1_current_register_to_amps(2048) == 0.0
    assert units.p1_current_register_to_amps(2148) == pytest.approx(0.45)
    assert units.amps_to_p1_current_register(-0.45) == 1948
    assert units.encode_bytes(MX64_P2["Goal Current"], -1) == b"\xff\xff"
    assert units.encode_bytes(MX64_P1["Goal Torque"], -5) == bytes([5, 0x04])
    assert units.decode(MX64_P2["Present Position"], 0xFFFFFFFE) == -2
    assert units.servo_amps_to_joint_nm(1.0, Joint(gear_ratio=2.0, direction=-1), KT) == -2 * KT
    assert units.limit_units(LIMIT_A, units.P2_CURRENT_UNIT_A) == 1220
    assert units.limit_units(LIMIT_A, units.P2_CURRENT_UNIT_A, register_limit=500) == 500
    with pytest.raises(ValueError):
        units.sign_magnitude_encode(1024)
    with pytest.raises(ValueError):
        units.sign_magnitude_decode(0x800)
    with pytest.raises(ValueError):
        units.encode(MX64_P2["Current Limit"], -1)
    with pytest.raises(ValueError):
        Joint(direction=0)


joints = st.builds(Joint, st.integers(0, 4095), st.sampled_from([-1, 1]),
                   st.floats(0.1, 10.0, allow_nan=False), st.just(4096))


@settings(max_examples=300, deadline=None)
@given(joints, st.integers(-(1 << 24), 1 << 24))
def test_counts_survive_a_round_trip_through_radians(joint, counts):
    assert units.rad_to_counts(units.counts_to_rad(counts, joint), joint) == counts


@settings(max_examples=300, deadline=None)
@given(joints, st.floats(-50.0, 50.0, allow_nan=False))
def test_radians_round_to_within_half_a_count(joint, angle):
    back = units.counts_to_rad(units.rad_to_counts(angle, joint), joint)
    assert abs(back - angle) <= joint.rad_per_count / 2 * (1 + 1e-9) + 1e-12


@settings(max_examples=300, deadline=None)
@given(joints, st.integers(-(1 << 20), 1 << 20))
def test_wrapped_counts_land_within_half_a_turn_of_the_same_angle(joint, counts):
    wrapped = units.counts_to_rad(counts % 4096, joint, wrap=True)
    half_turn = math.pi / joint.gear_ratio
    assert -half_turn - 1e-9 <= wrapped < half_turn + 1e-9
    turns = (units.counts_to_rad(counts, joint) - wrapped) / (2 * half_turn)
    assert turns == pytest.approx(round(turns), abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(joints, st.integers(-(1 << 20), 1 << 20), st.sampled_from([0.229, 0.114]))
def test_velocity_units_round_trip(joint, vel, unit_rpm):
    omega = units.velocity_to_rad_s(vel, joint, unit_rpm)
    assert units.rad_s_to_velocity(omega, joint, unit_rpm) == vel


@given(st.integers(-1023, 1023))
def test_sign_magnitude_round_trip(value):
    raw = units.sign_magnitude_encode(value)
    assert 0 <= raw <= 0x7FF and bool(raw & 0x400) == (value < 0)
    assert units.sign_magnitude_decode(raw) == value


@given(st.integers(0, 0x7FF).filter(lambda r: r != 0x400))  # 0x400 is "-0", which encodes as 0
def test_sign_magnitude_raw_round_trip(raw):
    assert units.sign_magnitude_encode(units.sign_magnitude_decode(raw)) == raw


@settings(max_examples=300, deadline=None)
@given(joints, st.floats(-50.0, 50.0, allow_nan=False), st.sampled_from([3.36e-3, 4.5e-3]),
       st.integers(0, 2000))
def test_goal_units_are_clipped_signed_and_within_half_a_unit(joint, torque, unit_a, limit):
    goal = units.goal_units(torque, joint, KT, unit_a, limit)
    assert abs(goal) <= limit
    servo_amps = joint.direction * torque / (joint.gear_ratio * KT)
    assert goal == 0 or (goal > 0) == (servo_amps > 0)
    if abs(servo_amps) / unit_a <= limit - 0.5:  # not clipped
        sent = units.units_to_joint_nm(goal, joint, KT, unit_a)
        assert abs(sent - torque) <= unit_a * KT * joint.gear_ratio / 2 * (1 + 1e-9)


@given(st.integers(0, 4095))
def test_p1_current_register_round_trip(raw):
    assert units.amps_to_p1_current_register(units.p1_current_register_to_amps(raw)) == raw


@given(st.integers(-1023, 1023))
def test_p1_load_round_trip(load):
    assert units.fraction_to_load(units.load_to_fraction(load)) == load
