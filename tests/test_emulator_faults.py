"""The emulator's fault injection, end to end, and torque off as the devices see it.

Bus faults (drop, corrupt, delay, noise) and device faults (a servo gone silent, a hardware
error), over the unmodified SDK on the emulator's ptys; fault windows count from the host's
first control cycle. Then the devices' own view of a host that switches everything off.
"""

from __future__ import annotations

import time

import pytest
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncWrite
from emulator_session import (
    HW_ERROR,
    IDS,
    OK,
    SETTINGS,
    TORQUE_ENABLE,
    current_mode_torque_on,
    session,
    u16,
    wait_for,
    wait_robot_time,
    zero_goals,
)
from mobets.drivers.protocol import dxl2
from mobets.drivers.wheels import BoardMissing, WheelBoards
from mobets.drivers.wheels.frames import Fault

# -- faults ----------------------------------------------------------------------------------------

def test_silent_servo_does_not_answer(cfg, scenario):
    with session(cfg, scenario, faults=("silent:id=2,from=0",)) as (_, port, ph, _b):
        assert ph.ping(port, 1) == (311, COMM_SUCCESS, 0)
        assert ph.raw.ping(port, 2)[1] == COMM_RX_TIMEOUT
        assert ph.ping(port, 3) == (311, COMM_SUCCESS, 0)
        assert ph.raw.read4ByteTxRx(port, 2, 132)[1] == COMM_RX_TIMEOUT


def test_silent_from_zero_holds_in_lockstep_before_any_cycle(cfg, scenario):
    """Robot time is 0 until the first cycle; a fault due at 0 must hold already."""
    with session(cfg, scenario, can_bus=True, lockstep=True, rate_hz=10.0,
                 faults=("silent:id=2,from=0,to=0.1",)) as (em, port, ph, bus):
        assert ph.ping(port, 1)[1] == COMM_SUCCESS
        assert ph.raw.ping(port, 2)[1] == COMM_RX_TIMEOUT
        assert em.robot.t == 0.0
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        # Servo 2 is unplugged, so its goal cannot arrive: the cycle must not wait for it,
        # or robot time would never reach the end of the fault's window.
        assert zero_goals(port, ph) == COMM_SUCCESS
        wb.write_torque(0.0, 0.0)
        assert wait_for(lambda: em.robot.clock.cycles == 1), em.robot.clock.cycles
        assert em.robot.t == pytest.approx(0.1)
        assert ph.ping(port, 2) == (311, COMM_SUCCESS, 0)  # plugged back in at t = 0.1


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_a_silent_wheel_board_answers_nothing_while_the_other_does(cfg, scenario, realtime):
    # Real time: the boards live in a process of their own, and the fault goes with them.
    with session(cfg, scenario, can_bus=True, lockstep=not realtime,
                 faults=("silent:board=left,from=0",)) as (_, _p, _ph, bus):
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        with pytest.raises(BoardMissing) as err:
            wb.configure(timeout=0.5)
        assert err.value.sides == ("left",)
        wb.sync()
        reading = wb.read(0.3)
        assert reading.missing == ("left",) and reading.right is not None


@pytest.mark.parametrize("realtime", [False, True], ids=["lockstep", "realtime"])
def test_a_board_fault_is_latched_and_reported(cfg, scenario, realtime):
    with session(cfg, scenario, can_bus=True, lockstep=not realtime,
                 faults=("hwerror:board=right,at=0,kind=overtemperature",)) as (_, _p, _ph, bus):
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        beats = wb.configure(timeout=0.5)
        assert beats["right"].faults == Fault.OVERTEMPERATURE
        assert beats["left"].faults == Fault.NONE
        wb.enable()  # refused by the board that has a fault
        wb.poll(0.1)
        assert wb.faults["right"] == Fault.OVERTEMPERATURE


def test_hwerror_sets_alert_and_needs_a_reboot(cfg, scenario):
    """Real time: the fault's time counts from the first control cycle, not from the
    emulator's start (the host takes seconds to set up)."""
    with session(cfg, scenario, faults=("hwerror:id=3,at=0.05,kind=overload",)) as (em, port, ph, _):
        wait_robot_time(em, 0.2)
        assert ph.read1ByteTxRx(port, 3, HW_ERROR) == (0, COMM_SUCCESS, 0)  # no cycle yet: not due
        assert zero_goals(port, ph) == COMM_SUCCESS  # the first control cycle: the fault clock starts
        wait_robot_time(em, em.robot.t + 0.2)
        value, result, error = ph.read1ByteTxRx(port, 3, HW_ERROR)
        assert result == COMM_SUCCESS and error & 0x80, error
        assert value == 0x20  # Hardware Error Status: overload
        assert ph.read1ByteTxRx(port, 1, HW_ERROR) == (0, COMM_SUCCESS, 0)
        result, error = ph.write1ByteTxRx(port, 3, TORQUE_ENABLE, 1)
        assert result == COMM_SUCCESS and error & 0x7F == dxl2.ErrorNumber.RESULT_FAIL and error & 0x80
        assert ph.read1ByteTxRx(port, 3, TORQUE_ENABLE)[0] == 0
        assert not em.robot.servos[2].torque_enabled
        result, _ = ph.reboot(port, 3)
        assert result == COMM_SUCCESS
        assert ph.read1ByteTxRx(port, 3, HW_ERROR) == (0, COMM_SUCCESS, 0)
        assert ph.write1ByteTxRx(port, 3, TORQUE_ENABLE, 1) == OK
        assert em.robot.servos[2].torque_enabled


def test_hwerror_at_its_robot_time_in_lockstep(cfg, scenario):
    """At 10 Hz one cycle is 0.1 s: before it servo 3 is healthy, after it shut down."""
    with session(cfg, scenario, can_bus=True, lockstep=True, rate_hz=10.0,
                 faults=("hwerror:id=3,at=0.05,kind=overload",)) as (em, port, ph, bus):
        current_mode_torque_on(port, ph, {})
        assert ph.read1ByteTxRx(port, 3, HW_ERROR) == (0, COMM_SUCCESS, 0)
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        assert zero_goals(port, ph) == COMM_SUCCESS
        wb.write_torque(0.0, 0.0)
        assert wait_for(lambda: em.robot.clock.cycles == 1)
        value, result, error = ph.read1ByteTxRx(port, 3, HW_ERROR)
        assert (value, result) == (0x20, COMM_SUCCESS) and error & 0x80
        assert ph.read1ByteTxRx(port, 3, TORQUE_ENABLE)[0] == 0  # shut down
        assert ph.read1ByteTxRx(port, 1, TORQUE_ENABLE) == (1, COMM_SUCCESS, 0)


def test_p1_hwerror_window_ends_and_torque_limit_can_be_restored(cfg, scenario):
    """P1: the condition cuts Torque Limit(34) to 0 and every status carries its bit; once
    it is gone (`to`), the host may write Torque Limit again (Mx64's docstring)."""
    with session(cfg, scenario, can_bus=True, lockstep=True, rate_hz=10.0, protocol=1,
                 faults=("hwerror:id=3,at=0,to=0.1,kind=overload",)) as (em, port, ph, bus):
        assert ph.write1ByteTxRx(port, 3, 70, 1) == (COMM_SUCCESS, 0x20)  # Torque Ctrl Mode Enable
        assert ph.write1ByteTxRx(port, 3, 24, 1) == (COMM_SUCCESS, 0x20)  # Torque Enable
        assert ph.read2ByteTxRx(port, 3, 34) == (0, COMM_SUCCESS, 0x20)
        assert ph.read2ByteTxRx(port, 1, 34) == (1023, COMM_SUCCESS, 0)
        assert not em.robot.servos[2].torque_enabled
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        sw = GroupSyncWrite(port, ph.raw, 71, 2)  # Goal Torque
        for i in IDS:
            sw.addParam(i, u16(0))
        assert sw.txPacket() == COMM_SUCCESS
        wb.write_torque(0.0, 0.0)
        assert wait_for(lambda: em.robot.clock.cycles == 1)
        assert ph.read2ByteTxRx(port, 3, 34) == (0, COMM_SUCCESS, 0)  # gone, not restored by itself
        assert ph.write2ByteTxRx(port, 3, 34, 1023) == OK
        assert ph.read2ByteTxRx(port, 3, 34) == (1023, COMM_SUCCESS, 0)
        assert em.robot.servos[2].torque_enabled


def test_drop_all_dynamixel_replies(cfg, scenario):
    with session(cfg, scenario, faults=("drop:bus=dynamixel,p=1",)) as (_, port, ph, _b):
        for i in IDS:
            assert ph.raw.ping(port, i)[1] == COMM_RX_TIMEOUT
            assert ph.raw.read4ByteTxRx(port, i, 132)[1] == COMM_RX_TIMEOUT


def test_corrupt_all_dynamixel_replies(cfg, scenario):
    with session(cfg, scenario, faults=("corrupt:bus=dynamixel,p=1",)) as (_, port, ph, _b):
        results = [ph.raw.read4ByteTxRx(port, i, 132)[1] for _ in range(4) for i in IDS]
    assert COMM_SUCCESS not in results, results
    # one flipped bit: a bad CRC mostly; a flipped header or ID leaves the SDK waiting
    assert COMM_RX_CORRUPT in results, results
    assert set(results) <= {COMM_RX_CORRUPT, COMM_RX_TIMEOUT}, results


# -- torque off, as the devices see it -------------------------------------------------------------

def test_host_disable_leaves_no_motor_with_torque(cfg, scenario):
    with session(cfg, scenario, can_bus=True) as (em, port, ph, bus):
        current_mode_torque_on(port, ph, {2: 300})
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        wb.configure(timeout=2.0)
        wb.enable()
        wb.write_torque(0.1, 0.1)
        wb.sync()
        assert wb.read(0.5).complete  # the boards have taken everything before the SYNC
        assert all(em.torque_states().values()), em.torque_states()
        for i in IDS:
            assert ph.write1ByteTxRx(port, i, TORQUE_ENABLE, 0) == OK
        wb.disable()
        wb.sync()
        assert wb.read(0.5).complete
        states = em.torque_states()
        assert set(states) == {"servo_1", "servo_2", "servo_3", "wheel_1", "wheel_2"}
        assert not any(states.values()), states
        time.sleep(0.02)
        assert not any(em.applied_torque()), em.applied_torque()
