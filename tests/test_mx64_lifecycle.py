"""The MX-64 driver's lifecycle (drivers.dynamixel.mx64) against emulated servos: activate,
deactivate and close, and a torque off that reaches every servo whatever the line holds (a
silent servo, lost confirmations, a transaction interrupted or timed out, a late status).

On both firmwares and both of mx64_rig's links, as test_mx64_driver.py.
"""

from __future__ import annotations

import time
from unittest import mock

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT
from mobets.drivers.dynamixel.errors import CommunicationError, LifecycleError, ServoErrors
from mobets.drivers.dynamixel.mx64 import Lifecycle
from mobets.drivers.dynamixel.tables import table_for
from mx64_rig import PROTOCOLS, goal_raw, make_rig  # noqa: F401 (make_rig is a fixture)


@PROTOCOLS
def test_activate_and_deactivate_switch_every_servo(make_rig, protocol):
    rig = make_rig(protocol)
    with pytest.raises(LifecycleError):
        rig.arm.read()
    rig.arm.configure()
    with pytest.raises(LifecycleError):
        rig.arm.write((0.0, 0.0, 0.0))

    rig.arm.activate()
    assert rig.arm.state is Lifecycle.ACTIVE
    assert all(d.torque_enabled for d in rig.devices.values())
    assert all(goal_raw(d) == 0 for d in rig.devices.values())
    if protocol == 1:
        assert all(d.value("Torque Ctrl Mode Enable") == 1 for d in rig.devices.values())

    rig.arm.write((1.0, 1.0, 1.0))
    rig.arm.deactivate()
    assert rig.arm.state is Lifecycle.INACTIVE
    assert not any(d.torque_enabled for d in rig.devices.values())
    assert all(goal_raw(d) == 0 for d in rig.devices.values())


@PROTOCOLS
def test_deactivate_disables_the_others_when_one_servo_is_silent(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    rig.silence(2)

    with pytest.raises(ServoErrors) as err:
        rig.arm.deactivate()

    assert list(err.value.errors) == [2]
    assert isinstance(err.value.errors[2], CommunicationError)
    assert "servo 2 (joint 2)" in str(err.value) and "torque is off on servo(s) 1, 3" in str(err.value)
    assert [rig.devices[i].torque_enabled for i in (1, 2, 3)] == [False, True, False]
    assert rig.arm.state is Lifecycle.INACTIVE


@PROTOCOLS
def test_deactivate_broadcasts_torque_off_when_no_servo_confirms(make_rig, protocol):
    """Their replies lost (a broken return line, a bus garbled by a late status): no servo
    can confirm its torque off, and the broadcast, which needs no reply, still takes."""
    rig = make_rig(protocol, retries=1)
    rig.arm.configure()
    rig.arm.activate()
    assert all(d.torque_enabled for d in rig.devices.values())
    rig.dropper.drop_next = 10**6

    with pytest.raises(ServoErrors) as err:
        rig.arm.deactivate()

    assert sorted(err.value.errors) == [1, 2, 3]
    assert "no servo confirmed torque off" in str(err.value) and "broadcast torque off" in str(err.value)
    assert not any(d.torque_enabled for d in rig.devices.values())
    assert rig.arm.state is Lifecycle.INACTIVE


@PROTOCOLS
def test_deactivate_after_an_interrupted_transaction_disables_every_servo(make_rig, protocol):
    """A Ctrl-C between the SDK's txPacket and rxPacket leaves the port marked busy and a
    status on its way. The torque off must still reach, and be confirmed by, every servo."""
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    ph, port = rig.arm.tx.ph, rig.arm.port
    # What the interrupt leaves behind: a read of Present Position sent, its reply unread.
    address = table_for(protocol)["Present Position"].address
    read = ph.readTx(port, 1, address, 4 if protocol == 2 else 2)
    assert read == 0 and port.is_using

    rig.arm.deactivate()  # raises if any servo did not confirm

    assert not any(d.torque_enabled for d in rig.devices.values())
    assert all(goal_raw(d) == 0 for d in rig.devices.values())
    assert rig.arm.state is Lifecycle.INACTIVE


@PROTOCOLS
def test_deactivate_after_a_finished_transaction_does_not_listen_to_a_quiet_line(make_rig, protocol):
    """A run that ended on its own leaves no transaction open: the torque off goes out at
    once, without first listening to the line for a status's timeout (a quarter second
    at this rig's margin, as at the end of every lock-step run)."""
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    rig.arm.read()
    transport = rig.arm.port.transport
    with mock.patch.object(transport, "read", wraps=transport.read) as read:
        assert rig.arm.port.abandon_transaction() == 0
    read.assert_not_called()
    rig.arm.deactivate()
    assert not any(d.torque_enabled for d in rig.devices.values())


@PROTOCOLS
def test_after_a_read_that_timed_out_the_line_is_listened_to_before_the_torque_off(make_rig, protocol):
    """The servos' statuses lost (or late, still on their way): the SDK frees the port at
    its timeout, and the torque off must not take a late status for its confirmation."""
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    ph, port = rig.arm.tx.ph, rig.arm.port
    address = table_for(protocol)["Present Position"].address
    rig.dropper.drop_next = 1
    _, result, _ = (ph.read4ByteTxRx if protocol == 2 else ph.read2ByteTxRx)(port, 1, address)
    assert result == COMM_RX_TIMEOUT and not port.is_using
    transport = port.transport
    with mock.patch.object(transport, "read", wraps=transport.read) as read:
        port.abandon_transaction()
    read.assert_called()


@PROTOCOLS
def test_a_late_status_left_on_the_line_is_dropped_before_the_torque_off(make_rig, protocol):
    """A read that timed out (the SDK marks the port free) and whose status came after:
    the bytes wait on the line, and the torque off's confirmations must not be read
    from them."""
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    ph, port = rig.arm.tx.ph, rig.arm.port
    address = table_for(protocol)["Present Position"].address
    assert ph.readTx(port, 1, address, 4 if protocol == 2 else 2) == 0
    port.is_using = False  # what the SDK's timeout leaves
    give_up = time.monotonic() + 5.0
    while not port.getBytesAvailable() and time.monotonic() < give_up:
        time.sleep(0.001)
    assert port.abandon_transaction() > 0 and not port.getBytesAvailable()
    rig.arm.deactivate()  # raises if any servo did not confirm
    assert not any(d.torque_enabled for d in rig.devices.values())


@PROTOCOLS
def test_close_switches_torque_off_and_ends_the_lifecycle(make_rig, protocol):
    rig = make_rig(protocol)
    rig.arm.configure()
    rig.arm.activate()
    rig.arm.close()
    assert not any(d.torque_enabled for d in rig.devices.values())
    assert rig.arm.state is Lifecycle.FINALIZED and not rig.arm.port.is_open
    with pytest.raises(LifecycleError):
        rig.arm.read()
