"""The host MX-64 driver (drivers.dynamixel.mx64) against emulated servos over real ptys:
configure, read, write, hardware errors, and the replies a stalled or noisy line leaves.

Every test runs on both firmwares: P2 (model 311, Sync Read at 126, Goal Current) and P1
(model 310, Bulk Read at 36, Goal Torque), and on both of mx64_rig's links (a pty, as a
U2D2 is reached, and an in-process null modem). Expected values are computed here from the
e-manual's units, not from mobets.drivers.dynamixel.units, so a wrong conversion fails.
The lifecycle's ways out are in test_mx64_lifecycle.py.
"""

from __future__ import annotations

import math
import time

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT
from mobets.drivers.dynamixel import TransportPortHandler
from mobets.drivers.dynamixel.errors import CommunicationError, ConfigurationError, DeviceError
from mobets.drivers.dynamixel.mx64 import Lifecycle, Mx64Arm
from mobets.drivers.dynamixel.tables import HardwareError
from mobets.drivers.protocol import dxl1, dxl2
from mobets.firmware_mock.dynamixel import Mx64
from mobets.firmware_mock.emulator import Emulator, EmulatorOptions
from mx64_rig import (  # noqa: F401 (make_rig is a fixture)
    ACTUATOR,
    BAUD,
    KT,
    LIMIT_A,
    PROTOCOLS,
    RAD_PER_COUNT,
    RPM,
    TIMING,
    OtherModel,
    goal_raw,
    make_rig,
)

from mobets.core.config import DynamixelBusConfig


# --- configure -----------------------------------------------------------------------------


@PROTOCOLS
def test_configure_sets_return_delay_status_level_and_mode(make_rig, protocol):
    if protocol == 2:
        devices = [Mx64(2, i, BAUD) for i in (1, 2, 3)]
        devices[0].write(68, b"\x01")  # SRL is RAM on P2: set it as a previous program left it
        devices[1].write(68, b"\x00")  # level 0: reads go unanswered, so the driver must write blind
    else:
        devices = [Mx64(1, i, BAUD, eeprom={"Status Return Level": s}) for i, s in ((1, 1), (2, 0), (3, 2))]
    rig = make_rig(protocol, devices)
    assert [d.value("Return Delay Time") for d in devices] == [250] * 3

    rig.arm.configure()

    assert rig.arm.state is Lifecycle.INACTIVE
    for d in devices:
        assert d.value("Return Delay Time") == 0
        assert d.status_return_level == 2
        assert not d.torque_enabled
        if protocol == 2:
            assert d.value("Operating Mode") == 0  # current mode
        else:
            assert d.value("Torque Ctrl Mode Enable") == 0  # RAM: left to activate()
    info = rig.arm.servos[2]
    assert (info.servo_id, info.joint, info.model_number) == (2, 2, 311 if protocol == 2 else 310)


@PROTOCOLS
def test_configure_rejects_a_wrong_model_before_touching_any_servo(make_rig, protocol):
    model = 310 if protocol == 2 else 1020
    devices = [Mx64(protocol, 1, BAUD), OtherModel(protocol, 2, model), Mx64(protocol, 3, BAUD)]
    rig = make_rig(protocol, devices)
    with pytest.raises(ConfigurationError) as err:
        rig.arm.configure()
    message = str(err.value)
    assert "servo 2 (joint 2)" in message and f"model {model}" in message
    assert "protocol = 1" in message if protocol == 2 else "XM430-W350" in message
    assert err.value.servo_id == 2
    assert rig.arm.state is Lifecycle.UNCONFIGURED
    assert [d.value("Return Delay Time") for d in devices] == [250] * 3


@PROTOCOLS
def test_configure_names_a_missing_servo(make_rig, protocol):
    rig = make_rig(protocol, [Mx64(protocol, 1, BAUD), Mx64(protocol, 3, BAUD)])
    with pytest.raises(ConfigurationError, match=r"servo 2 \(joint 2\) did not answer") as err:
        rig.arm.configure()
    cause = err.value.__cause__
    assert isinstance(cause, CommunicationError) and cause.servo_id == 2
    assert cause.result == COMM_RX_TIMEOUT and cause.result_text == "[TxRxResult] There is no status packet!"
    assert rig.arm.state is Lifecycle.UNCONFIGURED


def test_configure_refuses_a_port_of_the_other_protocol():
    port = TransportPortHandler.from_url("pty:///dev/null", BAUD, 1.0, TIMING)
    arm = Mx64Arm(port, DynamixelBusConfig(protocol=2), ACTUATOR)
    with pytest.raises(ConfigurationError, match="Protocol 1.0"):
        arm.configure()
    assert not port.is_open


# --- read ----------------------------------------------------------------------------------


@PROTOCOLS
def test_read_converts_what_the_servos_report(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    d = rig.devices
    if protocol == 2:
        d[1].set_present(2048 + 512, 100, 200, 120, 30)
        d[2].set_present(1000 - 1024, -50, -300, 120, 30)
        d[3].set_present(3000 - 2 * 4096, 7, 0, 120, 30)  # two turns back: P2 counts are multi-turn
        angles = (512 * RAD_PER_COUNT, 1024 * RAD_PER_COUNT, -2 * 4096 * RAD_PER_COUNT)
        velocities = (100 * 0.229 * RPM, 50 * 0.229 * RPM, 7 * 0.229 * RPM)
        torques = (200 * 3.36e-3 * KT, 300 * 3.36e-3 * KT, 0.0)
    else:
        d[1].set_present(2048 + 512, 100, 0, 120, 30, load_units=250)
        d[2].set_present(1000 - 1024, -50, 0, 120, 30, load_units=-100)
        d[3].set_present(3000 + 2000 + 4096, 7, 0, 120, 30, load_units=0)  # P1 wraps: reads 904
        angles = (512 * RAD_PER_COUNT, 1024 * RAD_PER_COUNT, 2000 * RAD_PER_COUNT)
        velocities = (100 * 0.114 * RPM, 50 * 0.114 * RPM, 7 * 0.114 * RPM)
        torques = (0.25 * KT * LIMIT_A, 0.1 * KT * LIMIT_A, 0.0)  # load in 0.1 % of stall torque

    state = rig.arm.read()

    assert state.ok and state.failed == ()
    assert state.positions_rad == pytest.approx(angles, rel=1e-12, abs=1e-12)
    assert state.velocities_rad_s == pytest.approx(velocities, rel=1e-12, abs=1e-12)
    assert state.torques_nm == pytest.approx(torques, rel=1e-12, abs=1e-12)


@PROTOCOLS
def test_read_matches_the_emulated_robots_joint_angles(protocol, cfg, scenario):
    # Lock-step: the plant moves only when a full cycle of setpoints arrives, so what the
    # servos report stays the plant's state while we read it.
    with Emulator(cfg, scenario, EmulatorOptions(protocol=protocol, lockstep=True)) as emu:
        port = TransportPortHandler.from_url("pty://" + emu.ports["dynamixel"], cfg.dynamixel.baud,
                                             float(protocol), TIMING)
        bus = cfg.dynamixel.model_copy(update={"protocol": protocol})
        with Mx64Arm(port, bus, cfg.actuators.arm, retry_budget_s=5.0) as arm:
            arm.configure()
            state = arm.read()
        theta = emu.robot.plant.theta[2:5]
    assert state.ok
    assert any(abs(t) > 0.1 for t in theta)  # a posture, not all zeros
    assert state.positions_rad == pytest.approx(tuple(theta), abs=0.5 * RAD_PER_COUNT + 1e-12)


@PROTOCOLS
def test_read_reports_a_silent_servo_and_still_reads_the_one_after_it(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.devices[3].set_present(3000 + 100, 0, 0, 120, 30)
    rig.silence(2)

    state = rig.arm.read()

    assert state.failed == (2,) and not state.ok
    assert math.isnan(state.positions_rad[1]) and math.isnan(state.torques_nm[1])
    assert state.positions_rad[2] == pytest.approx(100 * RAD_PER_COUNT)
    assert rig.arm.last_read_errors[2].result == COMM_RX_TIMEOUT
    assert rig.arm.counters["retries"] == 2  # asked twice more, for servo 2 alone


@PROTOCOLS
def test_a_dropped_reply_is_retried(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    before = rig.arm.counters
    rig.dropper.drop_next = 1

    state = rig.arm.read()

    assert rig.dropper.dropped == 1
    assert state.ok
    after = rig.arm.counters
    assert after["retries"] == before["retries"] + 1
    assert after["timeouts"] > before["timeouts"] and after["port_timeouts"] > before["port_timeouts"]


@PROTOCOLS
def test_without_retries_a_dropped_reply_is_a_failed_servo(make_rig, protocol):
    rig = make_rig(protocol, retries=0)
    rig.arm.configure()
    rig.dropper.drop_next = 1  # the first status of the group read: servo 1's
    state = rig.arm.read()
    assert state.failed == (1,)
    assert rig.arm.counters["retries"] == 0


@PROTOCOLS
def test_setting_up_and_shutting_down_retry_each_lost_reply(make_rig, protocol):
    # One reply in four lost, and no retry in the cycle: configure, activate and deactivate
    # have no deadline, and try each transaction again until it gets through.
    rig = make_rig(protocol, retries=0)
    rig.dropper.every = 4
    rig.arm.configure()
    rig.arm.activate()
    assert all(d.memory[rig.arm.table["Torque Enable"].address] == 1 for d in rig.devices.values())
    rig.arm.deactivate()
    assert all(d.memory[rig.arm.table["Torque Enable"].address] == 0 for d in rig.devices.values())
    assert rig.dropper.dropped >= 10 and rig.arm.counters["retries"] >= rig.dropper.dropped // 2
    rig.dropper.every, rig.dropper.drop_next = 0, 1
    with_cycle_policy = rig.arm.counters["retries"]
    assert rig.arm.read().failed == (1,)  # the cycle keeps its own budget: no retry
    assert rig.arm.counters["retries"] == with_cycle_policy


@PROTOCOLS
def test_without_setup_retries_a_lost_reply_stops_configure(make_rig, protocol):
    rig = make_rig(protocol, retries=0, setup_retries=0)
    rig.dropper.every = 4
    with pytest.raises((CommunicationError, ConfigurationError)):
        rig.arm.configure()


# --- write ---------------------------------------------------------------------------------


@PROTOCOLS
def test_write_sets_the_goal_registers_with_sign_and_clipping(make_rig, protocol):
    limit = {2: {"Current Limit": 500}, 1: {"Max Torque": 600}}[protocol]  # servo 3's own limit
    devices = [Mx64(protocol, 1, BAUD), Mx64(protocol, 2, BAUD), Mx64(protocol, 3, BAUD, eeprom=limit)]
    rig = make_rig(protocol, devices)
    rig.arm.configure()
    rig.arm.activate()

    sent = rig.arm.write((0.5, 0.5, -100.0))
    rig.arm.read()  # its reply comes after the servos have run the Sync Write

    unit = 3.36e-3 if protocol == 2 else 4.5e-3
    one = round(0.5 / KT / unit)  # P2: 102 (101.9); P1: 76 (76.1)
    config_limit = math.floor(LIMIT_A / unit)  # P2: 1220; P1: 911
    assert config_limit < (1941 if protocol == 2 else 1023)
    expected = (one, -one, -min(config_limit, 500 if protocol == 2 else 600))  # joint 2 mounted reversed
    assert tuple(goal_raw(rig.devices[i]) for i in (1, 2, 3)) == expected
    if protocol == 1:  # on the wire: sign-magnitude, bit 10 = CW
        raw = [rig.devices[i].memory[71] | rig.devices[i].memory[72] << 8 for i in (1, 2, 3)]
        assert raw == [one, 0x400 | one, 0x400 | 600]
    assert sent == pytest.approx((one * unit * KT, one * unit * KT, -abs(expected[2]) * unit * KT))

    rig.arm.write((0.0, -0.5, 2.0))
    rig.arm.read()
    assert goal_raw(rig.devices[2]) == one  # reversed: a negative joint torque is a positive current


@PROTOCOLS
def test_write_refuses_non_finite_torques_and_sends_nothing(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    rig.arm.write((0.5, 0.5, 0.5))
    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0)):
        with pytest.raises(ValueError):
            rig.arm.write(bad)
    rig.arm.read()
    assert goal_raw(rig.devices[1]) != 0


# --- hardware errors -----------------------------------------------------------------------


@PROTOCOLS
def test_overload_raises_device_error_and_reboot_clears_it(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    rig.devices[3].inject_hardware_error(HardwareError.OVERLOAD)

    with pytest.raises(DeviceError, match=r"servo 3 \(joint 3\).*overload") as err:
        rig.arm.read()
    assert err.value.hardware == HardwareError.OVERLOAD
    assert [f.servo_id for f in err.value.faults] == [3]
    assert rig.arm.hardware_errors() == {1: 0, 2: 0, 3: HardwareError.OVERLOAD}
    assert not rig.devices[3].torque_enabled  # the servo's own shutdown

    if protocol == 1:
        with pytest.raises(DeviceError, match="overload"):  # no Reboot on P1: the condition must go
            rig.arm.reboot(3)
        rig.devices[3].clear_hardware_error()
        assert rig.devices[3].value("Torque Limit") == 0
    rig.arm.reboot(3)

    assert rig.arm.read().ok
    assert rig.arm.hardware_errors() == {1: 0, 2: 0, 3: 0}
    assert rig.devices[3].value("Return Delay Time") == 0 and rig.devices[3].status_return_level == 2
    rig.arm.activate()
    assert rig.devices[3].torque_enabled
    if protocol == 1:
        assert rig.devices[3].value("Torque Limit") == 1023


def test_p2_shutdown_refuses_activate_with_the_decoded_alert(make_rig):
    rig = make_rig(2)
    rig.arm.configure()
    rig.devices[1].inject_hardware_error(HardwareError.OVERHEATING)
    with pytest.raises(DeviceError, match=r"activate: servo 1 \(joint 1\): hardware Alert: overheating.*reboot\(1\)"):
        rig.arm.activate()
    assert rig.arm.state is Lifecycle.INACTIVE
    assert not any(d.torque_enabled for d in rig.devices.values())


def test_group_read_runs_between_once_the_instruction_is_out_and_not_again_on_a_retry(cfg):
    """The arm's read lends its wire time to another bus: `between` runs after the Sync
    Read is sent and before its replies are taken; a retry's send does not run it again
    (the other bus's request is not repeated)."""
    from mobets.drivers.dynamixel.transactions import Transactions

    order: list[str] = []
    tx = Transactions.__new__(Transactions)
    tx.counters = type("C", (), {"transactions": 0, "retries": 0})()
    tx.retries, tx.retry_budget_s, tx.clock = 2, 1.0, lambda: 0.0
    tx._send_group_read = lambda *a: order.append("send") or 0  # COMM_SUCCESS
    replies = iter([({}, -3001), ({1: (b"\x00" * 10, 0)}, 0)])  # a timeout, then the reply
    tx._receive = lambda pending, length, between: order.append("receive") or next(replies)
    tx._count = lambda *a: None
    tx._device_crc = lambda error: False
    got, failed = tx.group_read("read", 126, 10, [1], between=lambda: order.append("between"))
    assert order == ["send", "between", "receive", "send", "receive"]
    assert list(got) == [1] and not failed


@PROTOCOLS
def test_read_runs_between_after_each_status_that_leaves_others_to_come(make_rig, protocol):
    """`between` takes the other bus's replies while the servos' are still on the wire:
    it runs once the Sync Read is out, then after the first and the second of three
    statuses, never after the last, so the read returns as soon as the third is in."""
    rig = make_rig(protocol)
    rig.arm.configure()
    seen: list[int] = []
    port = rig.arm.port
    before = port.counters.bytes_read
    state = rig.arm.read(between=lambda: seen.append(port.counters.bytes_read - before))
    assert not state.failed
    block = rig.arm.firmware.block[1]
    status = (11 if protocol == 2 else 6) + block  # one servo's status packet
    assert len(seen) == 3
    assert seen[0] == 0 and seen[1] >= status and seen[2] >= 2 * status


# --- the servos' own watchdog ---------------------------------------------------------------


@PROTOCOLS
def test_configure_arms_the_bus_watchdog_and_clears_one_that_tripped(make_rig, protocol):
    devices = [Mx64(protocol, i, BAUD) for i in (1, 2, 3)]
    if protocol == 2:  # servo 2 was left by a host that died with torque on
        devices[1].write(98, b"\x05")
        devices[1].write(64, b"\x01")
        devices[1].realtime_tick(0.0)
        devices[1].realtime_tick(10.0)
        assert devices[1].bus_watchdog_tripped
    rig = make_rig(protocol, devices)
    rig.arm.bus_watchdog_s = 0.1
    rig.arm.configure()
    if protocol == 2:
        assert [d.value("Bus Watchdog") for d in devices] == [5, 5, 5]  # 100 ms in 20 ms steps
        assert rig.arm.watchdog_cleared == (2,)
        rig.arm.activate()  # its Goal Current takes writes again
        assert all(d.torque_enabled for d in devices)
    else:
        assert rig.arm.watchdog_cleared == ()  # Protocol 1.0 has no watchdog to arm


@PROTOCOLS
def test_a_reply_later_than_its_timeout_is_not_taken_for_the_next_read(make_rig, protocol):
    """The late status of a timed-out read carries no register: the next reads must not
    take it for theirs (a `mobets check` once read a voltage limit as a temperature)."""
    rig = make_rig(protocol)
    rig.arm.configure()
    servo = rig.devices[1]
    names = ("ID", "Return Delay Time", "Temperature Limit", "Model Number")
    # later than the read's timeout (TIMING's 0.1 s margin), so the retry answers first
    rig.dropper.late_next, rig.dropper.late_s = 1, 0.15
    got = [rig.arm.tx.read(1, name, "test") for name in names]
    assert got == [servo.value(name) for name in names]
    assert rig.arm.tx.counters.timeouts >= 1  # the first read did time out and was retried


@PROTOCOLS
def test_a_late_reply_of_another_length_is_not_taken_for_the_next_read(make_rig, protocol):
    """A read that gave up leaves its reply on the way, later than the discard after it: the
    next read, of a 2-byte register, gets that 1-byte status first. The SDK's readTxRx
    slices two bytes from it anyway (the value and a CRC byte); the driver knows a status
    by its own length, so it asks again and reads the register's true value."""
    rig = make_rig(protocol)
    rig.arm.configure()
    servo, tx = rig.devices[1], rig.arm.tx
    two_bytes = "Current Limit" if protocol == 2 else "Max Torque"
    # past the read's timeout (~0.1 s) and the 0.1 s discard that follows its giving up
    rig.dropper.late_next, rig.dropper.late_s = 1, 0.25
    with pytest.raises(CommunicationError):
        tx.read(1, "Temperature Limit", "test", retries=0)
    assert tx.read(1, two_bytes, "test") == servo.value(two_bytes)
    assert tx.counters.misfits == 1
    assert tx.read(1, "Temperature Limit", "test") == servo.value("Temperature Limit")


@PROTOCOLS
def test_a_stray_status_of_another_length_is_no_servos_part_of_the_cycle_read(make_rig, protocol):
    """Servo 1's 1-byte status (a single read's late reply) arrives first while the cycle's
    group read waits: it is no servo's block of the read, which takes servo 1's own status
    after it, in the same attempt (taken as servo 1's, it was a short block: corrupt, and
    servo 1 asked again, a retry the cycle pays for)."""
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.devices[1].set_present(2048 + 512, 0, 0, 120, 30)
    rig.dropper.stray_next = dxl2.encode_status(1, 0, bytes([80])) if protocol == 2 else dxl1.encode(1, 0, bytes([80]))
    state = rig.arm.read()
    assert state.ok and state.failed == (), state
    assert state.positions_rad[0] == pytest.approx(512 * RAD_PER_COUNT, rel=1e-12)
    assert rig.arm.tx.counters.misfits == 1
    assert rig.arm.counters["retries"] == 0 and rig.arm.counters["corrupt"] == 0


@PROTOCOLS
def test_read_block_gives_each_register_as_a_read_of_it_alone(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.devices[2].set_present(1000 + 77, 0, 0, 118, 41)
    names = ("Model Number", "Return Delay Time", "Temperature Limit", "Present Position", "Present Temperature")
    block, error = rig.arm.tx.read_block(2, names, "test")
    assert error == 0 and set(block) == set(names)
    assert block == {name: rig.arm.tx.read(2, name, "test") for name in names}
    assert block["Present Position"] % 4096 == 1077 and block["Present Temperature"] == 41


@PROTOCOLS
def test_a_stray_status_before_a_pings_is_not_taken_for_it(make_rig, protocol):
    """The SDK's ping takes the model from whatever status came with the ID: a late 1-byte
    read's gave a P2 check "model: MX-28"-like nonsense. The ping's own status follows it."""
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.dropper.stray_next = dxl2.encode_status(1, 0, bytes([80])) if protocol == 2 else dxl1.encode(1, 0, bytes([80]))
    model, error = rig.arm.tx.ping(1)
    assert (model, error) == ((311, 0) if protocol == 2 else (None, 0))
    assert rig.arm.tx.counters.misfits == 1
