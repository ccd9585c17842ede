"""The unmodified dynamixel-sdk against emulated MX-64s over a real pseudo-terminal.

PortHandler opens the pty that PtyLink serves, exactly as it would open a U2D2, and the
SDK's own packet handlers and group helpers do the talking. Three servos, IDs 1-3, at
1 Mbps. The plain SDK busy-waits with a 34 ms timeout; only the refused Fast Sync Read
and the SRL 0 write wait that long here.

P1 bulk read: GroupBulkRead.txPacket() raises TypeError on Protocol 1.0 in SDK 4.1.0 (it
passes four arguments to Protocol1PacketHandler.bulkReadTx, which takes three;
docs/protocol-facts.md §4, hazard 4), so that test calls ph.bulkReadTx + ph.readRx itself.
"""

from __future__ import annotations

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from mobets.drivers.protocol import dxl1, dxl2
from mobets.firmware_mock.dynamixel import DynamixelBus, HardwareError, Mx64
from mobets.firmware_mock.pty_link import PtyLink
from sdk_patience import Patient

BAUD = 1_000_000
OK = (COMM_SUCCESS, 0)


def serve(protocol: int):
    devices = {i: Mx64(protocol, i, BAUD) for i in (1, 2, 3)}
    link = PtyLink(DynamixelBus(protocol, list(devices.values()), BAUD)).start()
    port = PortHandler(link.path)
    assert port.openPort() and port.setBaudRate(BAUD)
    return link, port, devices


@pytest.fixture
def p2():
    link, port, devices = serve(2)
    yield port, Patient(PacketHandler(2.0)), devices
    port.closePort()
    link.stop()
    assert link.error is None


@pytest.fixture
def p1():
    link, port, devices = serve(1)
    yield port, Patient(PacketHandler(1.0)), devices
    port.closePort()
    link.stop()
    assert link.error is None


def u16(value: int) -> int:
    return value & 0xFFFF


def s16(value: int) -> int:
    return value - 0x10000 if value & 0x8000 else value


def s32(value: int) -> int:
    return value - (1 << 32) if value & 0x8000_0000 else value


# -- Protocol 2.0 ----------------------------------------------------------------------------

def test_p2_ping_model_numbers(p2):
    port, ph, _ = p2
    for dxl_id in (1, 2, 3):
        assert ph.ping(port, dxl_id) == (311, COMM_SUCCESS, 0)
    assert ph.ping(port, 7)[1] == COMM_RX_TIMEOUT  # nobody home


def test_p2_fields_write_and_read(p2):
    port, ph, devices = p2
    assert ph.write1ByteTxRx(port, 1, 11, 0) == OK  # Operating Mode: current
    assert ph.write2ByteTxRx(port, 1, 38, 1500) == OK  # Current Limit
    assert ph.write1ByteTxRx(port, 1, 9, 10) == OK  # Return Delay Time
    assert ph.write2ByteTxRx(port, 1, 102, u16(-400)) == OK  # Goal Current
    assert ph.write1ByteTxRx(port, 1, 64, 1) == OK  # Torque Enable
    assert ph.read1ByteTxRx(port, 1, 11) == (0, *OK)
    assert ph.read2ByteTxRx(port, 1, 38) == (1500, *OK)
    assert ph.read1ByteTxRx(port, 1, 9) == (10, *OK)
    assert ph.read1ByteTxRx(port, 1, 68) == (2, *OK)
    assert ph.read1ByteTxRx(port, 1, 70) == (0, *OK)
    value, *result = ph.read2ByteTxRx(port, 1, 102)
    assert (s16(value), *result) == (-400, *OK)
    d = devices[1]
    assert d.torque_enabled and d.goal_current_raw == -400 and d.return_delay_s == pytest.approx(20e-6)


def test_p2_present_values_in_one_read(p2):
    port, ph, devices = p2
    devices[2].set_present(position_counts=-5000, velocity_units=33, current_units=-77, voltage=119, temperature=40)
    data, *result = ph.readTxRx(port, 2, 126, 10)
    assert result == list(OK)
    raw = bytes(data)
    assert (int.from_bytes(raw[0:2], "little", signed=True), int.from_bytes(raw[2:6], "little", signed=True),
            int.from_bytes(raw[6:10], "little", signed=True)) == (-77, 33, -5000)


def test_p2_status_return_level_0_silences_writes(p2):
    port, ph, devices = p2
    ph.write1ByteTxOnly(port, 3, 68, 0)
    assert ph.ping(port, 3) == (311, COMM_SUCCESS, 0)  # ping is always answered
    assert devices[3].status_return_level == 0
    assert ph.write1ByteTxRx(port, 3, 65, 1)[0] == COMM_RX_TIMEOUT
    assert devices[3].value("LED") == 1


def test_p2_group_sync_read_write_and_bulk_read(p2):
    port, ph, devices = p2
    for i, d in devices.items():
        d.set_present(1000 * i, 0, 10 * i, 118 + i, 30 + i)
    sync_read = GroupSyncRead(port, ph.raw, 132, 4)
    for i in (3, 1, 2):
        assert sync_read.addParam(i)
    assert sync_read.txRxPacket() == COMM_SUCCESS
    assert [s32(sync_read.getData(i, 132, 4)) for i in (1, 2, 3)] == [1000, 2000, 3000]

    sync_write = GroupSyncWrite(port, ph.raw, 102, 2)
    for i in (1, 2, 3):
        assert sync_write.addParam(i, list(u16(-50 * i).to_bytes(2, "little")))
    assert sync_write.txPacket() == COMM_SUCCESS
    assert [s16(ph.read2ByteTxRx(port, i, 102)[0]) for i in (1, 2, 3)] == [-50, -100, -150]

    bulk = GroupBulkRead(port, ph.raw)
    assert bulk.addParam(1, 132, 4) and bulk.addParam(2, 146, 1) and bulk.addParam(3, 126, 2)
    assert bulk.txRxPacket() == COMM_SUCCESS
    assert (bulk.getData(1, 132, 4), bulk.getData(2, 146, 1), bulk.getData(3, 126, 2)) == (1000, 32, 30)


def test_p2_fast_sync_read_is_refused(p2):
    port, ph, _ = p2
    fast = GroupSyncRead(port, ph.raw, 132, 4)
    assert fast.addParam(1) and fast.addParam(2)
    assert fast.fastSyncRead() == COMM_RX_TIMEOUT
    assert ph.ping(port, 1) == (311, COMM_SUCCESS, 0)  # and the bus is fine afterwards


def test_p2_error_statuses(p2):
    port, ph, _ = p2
    assert ph.write4ByteTxRx(port, 1, 132, 5) == (COMM_SUCCESS, 7)  # read-only: Access Error
    assert ph.write1ByteTxRx(port, 1, 64, 1) == OK
    assert ph.write1ByteTxRx(port, 1, 11, 0) == (COMM_SUCCESS, 7)  # EEPROM with torque on
    assert ph.write1ByteTxRx(port, 2, 11, 2) == (COMM_SUCCESS, 4)  # Data Range Error
    assert ph.write2ByteTxRx(port, 2, 116, 5) == (COMM_SUCCESS, 5)  # Data Length Error

    corrupted = bytearray(dxl2.encode(2, dxl2.Instruction.WRITE, (65).to_bytes(2, "little") + b"\x01"))
    corrupted[-1] ^= 0xA5
    port.clearPort()
    assert port.writePort(list(corrupted)) == len(corrupted)
    port.setPacketTimeoutMillis(2000)  # a reply must come: a stalled host may be slow with it
    status, result = ph.rxPacket(port, False)
    assert result == COMM_SUCCESS and (status[4], status[8]) == (2, 3)  # ID 2, CRC Error
    assert ph.read1ByteTxRx(port, 2, 65) == (0, *OK)  # not executed


def test_p2_shutdown_and_reboot(p2):
    port, ph, devices = p2
    assert ph.write1ByteTxRx(port, 2, 64, 1) == OK
    devices[2].inject_hardware_error(HardwareError.OVERLOAD)
    assert ph.read1ByteTxRx(port, 2, 64) == (0, COMM_SUCCESS, 0x80)
    assert ph.read1ByteTxRx(port, 2, 70) == (0x20, COMM_SUCCESS, 0x80)
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (COMM_SUCCESS, 0x81)  # Alert + Result Fail
    assert ph.reboot(port, 2) == (COMM_SUCCESS, 0x80)
    assert ph.read1ByteTxRx(port, 2, 70) == (0, *OK)
    assert ph.write1ByteTxRx(port, 2, 64, 1) == OK and devices[2].torque_enabled


# -- Protocol 1.0 ----------------------------------------------------------------------------

def test_p1_ping_model_numbers(p1):
    port, ph, _ = p1
    for dxl_id in (1, 2, 3):
        assert ph.ping(port, dxl_id) == (310, COMM_SUCCESS, 0)


def test_p1_fields_write_and_read(p1):
    port, ph, devices = p1
    assert ph.write1ByteTxRx(port, 2, 5, 0) == OK  # Return Delay Time
    assert ph.write1ByteTxRx(port, 2, 24, 1) == OK  # Torque Enable
    assert ph.write1ByteTxRx(port, 2, 70, 1) == OK  # Torque Ctrl Mode Enable
    assert ph.write2ByteTxRx(port, 2, 71, 1024 + 250) == OK  # Goal Torque, 250 x 4.5 mA CW
    assert [ph.read1ByteTxRx(port, 2, a)[0] for a in (5, 24, 70, 16)] == [0, 1, 1, 2]
    assert ph.read2ByteTxRx(port, 2, 71) == (1024 + 250, *OK)
    assert devices[2].goal_torque_raw == -250 and devices[2].torque_enabled
    ph.write1ByteTxOnly(port, 2, 16, 1)  # SRL 1: reads only
    assert ph.read1ByteTxRx(port, 2, 16) == (1, *OK)

    devices[3].set_present(3000, 200, 0, 121, 39, load_units=-300)
    data, *result = ph.readTxRx(port, 3, 36, 6)
    assert result == list(OK)
    assert data == [3000 & 0xFF, 3000 >> 8, 200, 0, (1024 + 300) & 0xFF, (1024 + 300) >> 8]


def test_p1_bulk_read_and_sync_write(p1):
    port, ph, devices = p1
    for i, d in devices.items():
        d.set_present(100 * i, 0, 0, 120, 30 + i)
    param = [2, 1, 36, 1, 2, 43, 2, 3, 36]  # (length, id, address) per device

    def bulk_read(raw):
        assert raw.bulkReadTx(port, param, len(param)) == COMM_SUCCESS
        return [raw.readRx(port, dxl_id, length) for length, dxl_id in ((2, 1), (1, 2), (2, 3))]

    replies = ph.exchange(port, bulk_read)
    assert replies == [([100, 0], *OK), ([32], *OK), ([44, 1], *OK)]

    sync_write = GroupSyncWrite(port, ph.raw, 32, 2)  # Moving Speed
    for i in (1, 2, 3):
        assert sync_write.addParam(i, [10 * i, 0])
    assert sync_write.txPacket() == COMM_SUCCESS
    assert [ph.read2ByteTxRx(port, i, 32)[0] for i in (1, 2, 3)] == [10, 20, 30]


def test_p1_error_statuses_and_shutdown(p1):
    port, ph, devices = p1
    assert ph.write2ByteTxRx(port, 1, 36, 5) == (COMM_SUCCESS, 0x08)  # read-only: Range bit
    assert ph.write1ByteTxRx(port, 1, 24, 3) == (COMM_SUCCESS, 0x08)
    corrupted = bytearray(dxl1.encode(1, dxl1.Instruction.WRITE, b"\x19\x01"))
    corrupted[-1] ^= 0x0F
    port.clearPort()
    assert port.writePort(list(corrupted)) == len(corrupted)
    port.setPacketTimeoutMillis(2000)  # a reply must come: a stalled host may be slow with it
    status, result = ph.rxPacket(port)
    assert result == COMM_SUCCESS and (status[2], status[4]) == (1, 0x10)  # Checksum bit

    assert ph.write1ByteTxRx(port, 1, 24, 1) == OK
    devices[1].inject_hardware_error(HardwareError.OVERLOAD)
    assert ph.read2ByteTxRx(port, 1, 34) == (0, COMM_SUCCESS, 0x20)  # Torque Limit dropped to 0
    assert not devices[1].torque_enabled
    devices[1].clear_hardware_error()
    assert ph.write2ByteTxRx(port, 1, 34, 1023) == OK and devices[1].torque_enabled
