"""The drivers' suite, written once and run on every backend (python-can's back-to-back
pattern): the emulated robot over an in-process null modem, the emulated robot over a
pty, and the real robot when the environment names its ports:

    MOBETS_TEST_DYNAMIXEL=/dev/ttyUSB0 [MOBETS_TEST_PROTOCOL=1|2] \\
    MOBETS_TEST_CAN=slcan:/dev/ttyACM0  python -m pytest tests/test_drivers_b2b.py

The tests use the drivers' public API only, and on hardware they command zero torque
only: every servo and board ends torque-off. The IDs, zero counts and nodes are the
shipped configuration's (configs/mobets.toml), as `mobets run --port` uses them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from mobets.drivers.dynamixel import PacketTiming, TransportPortHandler
from mobets.drivers.dynamixel.mx64 import Lifecycle, Mx64Arm
from mobets.drivers.transport.null_modem import NullModem
from mobets.drivers.wheels import BusSettings, WheelBoards
from mobets.drivers.wheels.can_io import open_can_bus
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.pty_link import PtyLink
from mobets.firmware_mock.wheels import BoardConfig, SlcanAdapter, WheelBoard

from mobets.core.config import load_config

CFG = load_config()
HARDWARE_PORT = os.environ.get("MOBETS_TEST_DYNAMIXEL")
HARDWARE_CAN = os.environ.get("MOBETS_TEST_CAN")
HARDWARE_PROTOCOL = int(os.environ.get("MOBETS_TEST_PROTOCOL", CFG.dynamixel.protocol))
on_hardware = lambda name: pytest.param(  # noqa: E731
    "hardware", marks=pytest.mark.skipif(not os.environ.get(name), reason=f"{name} names no port"))
BACKENDS = ["null", "pty", on_hardware("MOBETS_TEST_DYNAMIXEL")]
WHEEL_BACKENDS = ["null", "pty", on_hardware("MOBETS_TEST_CAN")]
TIMING = PacketTiming(margin_s=0.1)  # this VM stalls at times; a stall must not lose a reply


class Served:
    """An emulated device side behind a null modem or a pty, by URL."""

    def __init__(self, endpoint, kind: str, scheme: str = "pty://"):
        if kind == "null":
            self._modem = NullModem(endpoint)
            self.path, self.url, self._link = self._modem.url, self._modem.url, None
        else:
            self._link = PtyLink(endpoint).start()
            self.path, self.url, self._modem = self._link.path, scheme + self._link.path, None

    def close(self) -> None:
        if self._link is not None:
            self._link.stop()
            assert self._link.error is None
        else:
            self._modem.close()


@dataclass
class ArmRig:
    arm: Mx64Arm
    protocol: int


@pytest.fixture(params=BACKENDS)
def arm_rig(request) -> Iterator[ArmRig]:
    bus_cfg = CFG.dynamixel
    served = None
    if request.param == "hardware":
        url, protocol = HARDWARE_PORT, HARDWARE_PROTOCOL
    else:
        protocol = bus_cfg.protocol
        servos = [Mx64(protocol, i, bus_cfg.baud) for i in bus_cfg.ids]
        served = Served(DynamixelBus(protocol, servos, bus_cfg.baud), request.param)
        url = served.url
    bus_cfg = bus_cfg.model_copy(update={"protocol": protocol})
    port = TransportPortHandler.from_url(url, bus_cfg.baud, float(protocol), TIMING)
    arm = Mx64Arm(port, bus_cfg, CFG.actuators.arm, retry_budget_s=1.0)
    try:
        yield ArmRig(arm, protocol)
    finally:
        arm.close()
        if served is not None:
            served.close()


def test_the_arm_configures_every_servo_of_the_configuration(arm_rig):
    arm = arm_rig.arm
    arm.configure()
    assert arm.state is Lifecycle.INACTIVE
    assert sorted(arm.servos) == sorted(CFG.dynamixel.ids)
    assert {info.model_number for info in arm.servos.values()} == {311 if arm_rig.protocol == 2 else 310}
    assert all(info.goal_limit > 0 for info in arm.servos.values())
    assert all(not bits for bits in arm.hardware_errors().values())


def test_a_cycle_reads_every_joint_and_a_zero_torque_goes_out_as_zero(arm_rig):
    arm = arm_rig.arm
    arm.configure()
    arm.activate()
    state = arm.read()
    assert state.failed == () and len(state.positions_rad) == len(CFG.dynamixel.ids)
    assert all(math.isfinite(x) for x in (*state.positions_rad, *state.velocities_rad_s, *state.torques_nm))
    assert arm.write((0.0,) * len(CFG.dynamixel.ids)) == (0.0,) * len(CFG.dynamixel.ids)
    assert arm.read().failed == ()


def test_deactivate_leaves_every_servo_torque_off_and_close_finalizes(arm_rig):
    arm = arm_rig.arm
    arm.configure()
    arm.activate()
    arm.deactivate()
    assert arm.state is Lifecycle.INACTIVE
    assert [arm.tx.read(sid, "Torque Enable", "check") for sid in CFG.dynamixel.ids] == [0] * len(CFG.dynamixel.ids)
    arm.close()
    assert arm.state is Lifecycle.FINALIZED
    arm.close()  # twice is allowed


# --- the wheel boards ------------------------------------------------------------------------------


@pytest.fixture(params=WHEEL_BACKENDS)
def wheels(request) -> Iterator[WheelBoards]:
    can_cfg, wheel = CFG.can, CFG.actuators.wheel
    served = None
    if request.param == "hardware":
        interface, _, channel = HARDWARE_CAN.partition(":")
        kwargs = {}
    else:
        boards = [WheelBoard(BoardConfig.from_actuator(n, wheel)) for n in can_cfg.nodes]
        served = Served(SlcanAdapter(boards, bitrate=can_cfg.bitrate), request.param)
        interface, channel, kwargs = "slcan", served.path, {"sleep_after_open": 0}
    bus = open_can_bus(interface, channel, can_cfg.bitrate, **kwargs)
    right, left = can_cfg.nodes
    client = WheelBoards(bus, wheel, BusSettings(right_node=right, left_node=left))
    try:
        yield client
    finally:
        try:
            client.disable()
        finally:
            bus.shutdown()
            if served is not None:
                served.close()


def test_both_boards_answer_configure_and_a_sync(wheels):
    heartbeats = wheels.configure(timeout=2.0)
    assert set(heartbeats) == {"right", "left"}
    wheels.sync()
    reading = wheels.read(0.5)
    assert reading.complete and not reading.faults, reading
    assert all(math.isfinite(s.angle_rad) for s in (reading.right, reading.left))


def test_a_zero_torque_cycle_and_a_disable_leave_no_fault(wheels):
    wheels.configure(timeout=2.0)
    wheels.enable()
    for _ in range(3):
        wheels.sync()
        assert wheels.read(0.5).complete
        assert wheels.write_torque(0.0, 0.0) == (0, 0)
    wheels.disable()
    wheels.sync()
    reading = wheels.read(0.5)
    reading.raise_for_status()  # BoardFault or BoardMissing, naming the side
