"""The two firmware strategies against the ROBOTIS e-manual's control tables and units
(docs/protocol-facts.md). Expected values are written from the manual here, not from
mobets.drivers.dynamixel.units."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from mobets.drivers.dynamixel.firmware import P1Firmware, P2Firmware, firmware_for
from mobets.drivers.dynamixel.units import Joint


@dataclass(frozen=True)
class Actuator:  # the ServoActuator a driver asks for
    torque_constant_nm_per_a: float = 1.46
    torque_limit_nm: float = 1.46 * 4.1
    counts_per_rev: int = 4096
    velocity_unit_rpm: float = 0.229
    current_limit_a: float = 4.1


def test_each_protocol_gets_its_own_firmware_once():
    assert isinstance(firmware_for(2), P2Firmware) and isinstance(firmware_for(1), P1Firmware)
    with pytest.raises(ValueError, match="protocol must be 1 or 2"):
        firmware_for(3)


def test_the_state_block_and_setpoint_registers_are_the_manuals():
    p2, p1 = firmware_for(2), firmware_for(1)
    # MX-64(2.0): Present Current 126 (2), Present Velocity 128 (4), Present Position 132 (4)
    assert p2.block == (126, 10) and p2.goal == "Goal Current" and p2.model_number == 311
    assert (p2.effort.address, p2.velocity.address, p2.position.address) == (126, 128, 132)
    # MX-64T Protocol 1.0: Present Position 36 (2), Present Speed 38 (2), Present Load 40 (2)
    assert p1.block == (36, 6) and p1.goal == "Goal Torque" and p1.model_number == 310
    assert (p1.position.address, p1.velocity.address, p1.effort.address) == (36, 38, 40)


def test_p2_reads_multi_turn_position_current_and_the_configured_velocity_unit():
    joint, actuator = Joint(zero_count=2048), Actuator()
    angle, velocity, torque = firmware_for(2).joint_values(2048 + 4096 + 1024, 100, 200, joint, actuator)
    assert angle == pytest.approx(2 * math.pi + math.pi / 2)  # no wrap: Extended position
    assert velocity == pytest.approx(100 * 0.229 * 2 * math.pi / 60)
    assert torque == pytest.approx(200 * 3.36e-3 * 1.46)  # 3.36 mA per unit of Present Current


def test_p1_wraps_position_and_takes_torque_from_the_load_fraction():
    joint, actuator = Joint(zero_count=2048), Actuator(velocity_unit_rpm=99.0)  # P1 ignores it
    angle, velocity, torque = firmware_for(1).joint_values(2048 + 1024, 100, -512, joint, actuator)
    assert angle == pytest.approx(math.pi / 2)
    assert velocity == pytest.approx(100 * 0.114 * 2 * math.pi / 60)  # Present Speed: 0.114 rpm per unit
    assert torque == pytest.approx(-512 * 0.001 * 1.46 * 4.1)  # Present Load: 0.1 % of full scale per unit


def test_only_p1_caps_the_goal_at_its_sign_magnitude_range():
    assert firmware_for(1).goal_cap(2047) == 1023 and firmware_for(1).goal_cap(500) == 500
    assert firmware_for(2).goal_cap(2047) == 2047
