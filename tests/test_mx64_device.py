"""Emulated MX-64s in process: bytes into DynamixelBus, replies decoded with the codecs.

Every expectation comes from the e-manual (control tables, error numbers, broadcast and
Status Return Level rules) or from the emulator's documented choices (bus.py docstring).
Reply times are checked arithmetically against the wire model, never against a clock.
"""

from __future__ import annotations

import pytest
from mobets.drivers.protocol import dxl1, dxl2
from mobets.firmware_mock.dynamixel import (
    MX64_P1,
    MX64_P2,
    DynamixelBus,
    HardwareError,
    Mx64,
    OperatingMode,
)
from mobets.firmware_mock.dynamixel.control_table import Access, Area

BAUD = 1_000_000
BYTE_S = 10 / BAUD
I2, I1 = dxl2.Instruction, dxl1.Instruction
ACCESS, RANGE, LENGTH, LIMIT, CRC, INSTRUCTION, RESULT_FAIL = 7, 4, 5, 6, 3, 2, 1


def le(value: int, size: int) -> bytes:
    return (value & ((1 << 8 * size) - 1)).to_bytes(size, "little")


def sle(data: bytes) -> int:
    return int.from_bytes(data, "little", signed=True)


class P2:
    """Three MX-64(2.0)s, IDs 1..3, on a 1 Mbps bus; a tiny host that speaks bytes."""

    def __init__(self, ids=(1, 2, 3), **kw):
        self.devs = [Mx64(2, i, BAUD, **kw) for i in ids]
        self.bus = DynamixelBus(2, self.devs, BAUD)
        self.now = 0.0

    def dev(self, dxl_id: int) -> Mx64:
        return self.bus.devices_by_id[dxl_id]

    def send(self, raw: bytes, now: float | None = None) -> list[tuple[float, dxl2.Frame]]:
        self.now = self.now + 1.0 if now is None else now
        out = self.bus.receive(raw, self.now)
        frames = []
        for when, packet in out:
            used, frame = dxl2.decode(packet)
            assert used == len(packet) and frame.crc_ok
            frames.append((when, frame))
        return frames

    def tx(self, dxl_id, instruction, params=b""):
        return [f for _, f in self.send(dxl2.encode(dxl_id, instruction, params))]

    def write(self, dxl_id, address, data: bytes) -> int:
        (status,) = self.tx(dxl_id, I2.WRITE, le(address, 2) + data)
        return status.error

    def read(self, dxl_id, address, length) -> tuple[int, bytes]:
        (status,) = self.tx(dxl_id, I2.READ, le(address, 2) + le(length, 2))
        return status.error, status.params


class P1:
    def __init__(self, ids=(1, 2, 3), **kw):
        self.devs = [Mx64(1, i, BAUD, **kw) for i in ids]
        self.bus = DynamixelBus(1, self.devs, BAUD)
        self.now = 0.0

    def dev(self, dxl_id: int) -> Mx64:
        return self.bus.devices_by_id[dxl_id]

    def send(self, raw: bytes) -> list[dxl1.Frame]:
        self.now += 1.0
        frames = []
        for _, packet in self.bus.receive(raw, self.now):
            used, frame = dxl1.decode(packet)
            assert used == len(packet) and frame.checksum_ok
            frames.append(frame)
        return frames

    def tx(self, dxl_id, instruction, params=b""):
        return self.send(dxl1.encode(dxl_id, instruction, params))

    def write(self, dxl_id, address, data: bytes) -> int:
        (status,) = self.tx(dxl_id, I1.WRITE, bytes([address]) + data)
        return status.code

    def read(self, dxl_id, address, length) -> tuple[int, bytes]:
        (status,) = self.tx(dxl_id, I1.READ, bytes([address, length]))
        return status.code, status.params


# -- the tables against the e-manual's own rows ----------------------------------------

@pytest.mark.parametrize("table, address, size, name, access, area, initial", [
    (MX64_P2, 0, 2, "Model Number", "R", "EEPROM", 311),
    (MX64_P2, 9, 1, "Return Delay Time", "RW", "EEPROM", 250),
    (MX64_P2, 11, 1, "Operating Mode", "RW", "EEPROM", 3),
    (MX64_P2, 38, 2, "Current Limit", "RW", "EEPROM", 1941),
    (MX64_P2, 44, 4, "Velocity Limit", "RW", "EEPROM", 435),
    (MX64_P2, 63, 1, "Shutdown", "RW", "EEPROM", 52),
    (MX64_P2, 64, 1, "Torque Enable", "RW", "RAM", 0),
    (MX64_P2, 68, 1, "Status Return Level", "RW", "RAM", 2),
    (MX64_P2, 70, 1, "Hardware Error Status", "R", "RAM", 0),
    (MX64_P2, 102, 2, "Goal Current", "RW", "RAM", 0),
    (MX64_P2, 126, 2, "Present Current", "R", "RAM", 0),
    (MX64_P2, 128, 4, "Present Velocity", "R", "RAM", 0),
    (MX64_P2, 132, 4, "Present Position", "R", "RAM", 0),
    (MX64_P2, 222, 2, "Indirect Address 28", "RW", "RAM", 251),
    (MX64_P2, 632, 2, "Indirect Address 56", "RW", "RAM", 661),
    (MX64_P2, 661, 1, "Indirect Data 56", "RW", "RAM", 0),
    (MX64_P1, 0, 2, "Model Number", "R", "EEPROM", 310),
    (MX64_P1, 4, 1, "Baud Rate", "RW", "EEPROM", 34),
    (MX64_P1, 5, 1, "Return Delay Time", "RW", "EEPROM", 250),
    (MX64_P1, 16, 1, "Status Return Level", "RW", "EEPROM", 2),
    (MX64_P1, 18, 1, "Shutdown", "RW", "EEPROM", 36),
    (MX64_P1, 24, 1, "Torque Enable", "RW", "RAM", 0),
    (MX64_P1, 36, 2, "Present Position", "R", "RAM", 0),
    (MX64_P1, 40, 2, "Present Load", "R", "RAM", 0),
    (MX64_P1, 70, 1, "Torque Ctrl Mode Enable", "RW", "RAM", 0),
    (MX64_P1, 71, 2, "Goal Torque", "RW", "RAM", 0),
])
def test_control_table_rows(table, address, size, name, access, area, initial):
    item = table[name]
    assert (item.address, item.size, item.access, item.area, item.initial) == \
        (address, size, Access(access), Area(area), initial)
    assert table.at(address + size - 1) is item


def test_initial_values_that_copy_other_items():
    assert Mx64(1).value("Torque Limit") == 1023  # "reset to the value of Max Torque"
    assert Mx64(2, eeprom={"PWM Limit": 600}).value("Goal PWM") == 600


# -- identity ------------------------------------------------------------------------------

def test_p2_ping_reports_model_311_and_firmware():
    (status,) = P2().tx(2, I2.PING)
    assert (status.id, status.error, status.params) == (2, 0, bytes([311 & 0xFF, 311 >> 8, 44]))


def test_p1_ping_and_model_number_310():
    host = P1()
    (status,) = host.tx(3, I1.PING)
    assert (status.id, status.code, status.params) == (3, 0, b"")
    assert host.read(3, 0, 2) == (0, le(310, 2))


def test_absent_id_gets_no_reply():
    assert P2().tx(9, I2.PING) == [] and P1().tx(9, I1.PING) == []


# -- the fields a host driver uses ---------------------------------------------------------

@pytest.mark.parametrize("address, size, value", [
    (64, 1, 1),  # Torque Enable
    (9, 1, 0),  # Return Delay Time
    (102, 2, -500),  # Goal Current, signed
    (38, 2, 1200),  # Current Limit
])
def test_p2_written_fields_read_back(address, size, value):
    host = P2()
    assert host.write(1, address, le(value, size)) == 0
    error, data = host.read(1, address, size)
    assert error == 0 and int.from_bytes(data, "little", signed=value < 0) == value


def test_p2_operating_mode_and_goal_current_reach_physics():
    host = P2()
    assert host.write(1, 11, b"\x00") == 0
    assert host.write(1, 102, le(-321, 2)) == 0
    assert host.write(1, 64, b"\x01") == 0
    d = host.dev(1)
    assert d.operating_mode is OperatingMode.CURRENT and d.torque_enabled and d.goal_current_raw == -321
    assert host.read(1, 70, 1) == (0, b"\x00")  # Hardware Error Status


def test_p2_present_current_velocity_position_in_one_read():
    host = P2()
    host.dev(2).set_present(position_counts=-70000, velocity_units=-55, current_units=123, voltage=121,
                            temperature=37)
    error, data = host.read(2, 126, 10)
    assert error == 0 and (sle(data[0:2]), sle(data[2:6]), sle(data[6:10])) == (123, -55, -70000)
    assert host.read(2, 144, 3) == (0, le(121, 2) + bytes([37]))


def test_p2_homing_offset_shifts_present_position():
    host = P2()
    host.dev(1).set_present(1000, 0, 0, 120, 30)
    assert host.write(1, 20, le(-100, 4)) == 0
    assert sle(host.read(1, 132, 4)[1]) == 900


def test_p1_fields_read_back_and_reach_physics():
    host = P1()
    for address, data in [(24, b"\x01"), (70, b"\x01"), (71, le(1024 + 300, 2)), (5, b"\x00")]:
        assert host.write(1, address, data) == 0
        assert host.read(1, address, len(data)) == (0, data)
    assert host.tx(1, I1.WRITE, b"\x10\x01") == []  # SRL 1: the write itself goes unanswered
    assert host.read(1, 16, 1) == (0, b"\x01")
    d = host.dev(1)
    assert d.torque_enabled and d.operating_mode is OperatingMode.CURRENT and d.goal_torque_raw == -300


def test_p1_goal_torque_ignored_unless_torque_mode():
    host = P1()
    assert host.write(1, 71, le(200, 2)) == 0
    assert host.dev(1).goal_torque_raw is None


def test_p1_present_position_speed_load_sign_magnitude():
    host = P1()
    host.dev(2).set_present(5000, -100, 50, 118, 41, load_units=-250)
    error, data = host.read(2, 36, 8)
    assert error == 0
    assert data == le(5000 % 4096, 2) + le(1024 + 100, 2) + le(1024 + 250, 2) + bytes([118, 41])
    assert host.read(2, 68, 2) == (0, le(2048 + 50, 2))  # Current: 2048 is no current


# -- error statuses ------------------------------------------------------------------------

def test_p2_access_errors():
    host = P2()
    assert host.write(1, 132, le(5, 4)) == ACCESS  # Present Position is read-only
    assert host.write(1, 66, b"\x00") == ACCESS  # undefined address
    assert host.read(1, 661, 2) == (ACCESS, b"")  # past the end of the table
    assert host.write(1, 64, b"\x01") == 0
    assert host.write(1, 11, b"\x00") == ACCESS  # EEPROM while torque is on
    assert host.dev(1).operating_mode is OperatingMode.POSITION


def test_p2_range_length_and_limit_errors_change_nothing():
    host = P2()
    assert host.write(1, 11, b"\x02") == RANGE  # no Operating Mode 2
    assert host.write(1, 64, b"\x02") == RANGE
    assert host.write(1, 102, le(2000, 2)) == RANGE  # outside -1941..1941
    assert host.write(1, 38, le(1942, 2)) == RANGE  # Current Limit is 0..1941
    assert host.write(1, 116, le(7, 2)) == LENGTH  # 2 of Goal Position's 4 bytes
    assert host.write(1, 38, le(500, 2)) == 0
    assert host.write(1, 102, le(-501, 2)) == LIMIT  # beyond Current Limit
    assert host.write(1, 116, le(4096, 4)) == LIMIT  # beyond Max Position Limit in position mode
    assert host.write(1, 11, b"\x04") == 0
    assert host.write(1, 116, le(4096, 4)) == 0  # extended position mode ignores the limits
    assert host.read(1, 102, 2) == (0, le(0, 2))


def test_p2_multi_item_write_is_all_or_nothing():
    host = P2()
    # LED(65) ok, reserved 66-67 skipped, Status Return Level(68) = 3 out of range
    assert host.write(1, 65, b"\x01\x00\x00\x03") == RANGE
    assert host.read(1, 65, 1) == (0, b"\x00")
    assert host.write(1, 65, b"\x01\x00\x00\x02") == 0
    assert host.read(1, 65, 4) == (0, b"\x01\x00\x00\x02")


def test_p2_crc_error_status_and_no_execution():
    host = P2()
    packet = bytearray(dxl2.encode(1, I2.WRITE, le(65, 2) + b"\x01"))
    packet[-1] ^= 0x5A
    ((_, status),) = host.send(bytes(packet))
    assert (status.id, status.error) == (1, CRC)
    assert host.read(1, 65, 1) == (0, b"\x00")
    bad_broadcast = bytearray(dxl2.encode(0xFE, I2.WRITE, le(65, 2) + b"\x01"))
    bad_broadcast[-2] ^= 1
    assert host.send(bytes(bad_broadcast)) == []


def test_p2_instruction_errors():
    host = P2()
    assert [s.error for s in host.tx(1, 0x77)] == [INSTRUCTION]
    assert [s.error for s in host.tx(1, I2.ACTION)] == [INSTRUCTION]  # nothing registered


def test_p1_error_bits():
    host = P1()
    assert host.write(1, 36, le(5, 2)) == 0x08  # read-only: out of the range for use
    assert host.write(1, 24, b"\x02") == 0x08
    assert host.write(1, 6, le(1000, 2)) == 0
    assert host.write(1, 30, le(500, 2)) == 0x02  # below CW Angle Limit: Angle Limit Error
    assert host.write(1, 34, le(100, 2)) == 0
    assert host.write(1, 71, le(101, 2)) == 0x08  # Goal Torque above Torque Limit
    assert [s.code for s in host.tx(1, 0x08)] == [0x40]  # Reboot is not a P1 instruction
    packet = bytearray(dxl1.encode(1, I1.WRITE, b"\x19\x01"))
    packet[-1] ^= 0xFF
    assert [s.code for s in host.send(bytes(packet))] == [0x10]
    assert host.read(1, 25, 1) == (0, b"\x00")


def test_p1_lock_protects_eeprom_until_power_cycle():
    host = P1()
    assert host.write(1, 47, b"\x01") == 0
    assert host.write(1, 5, b"\x00") == 0x08
    assert host.write(1, 47, b"\x00") == 0x08
    host.dev(1).reboot()
    assert host.write(1, 5, b"\x00") == 0


# -- Status Return Level and Return Delay Time ---------------------------------------------

def test_p2_status_return_levels():
    host = P2()
    assert host.tx(1, I2.WRITE, le(68, 2) + b"\x01") == []  # the level in force after the write decides
    assert host.read(1, 68, 1) == (0, b"\x01")
    assert host.tx(1, I2.WRITE, le(65, 2) + b"\x01") == []  # executed, not answered
    assert host.read(1, 65, 1) == (0, b"\x01")
    assert host.tx(1, I2.WRITE, le(68, 2) + b"\x00") == []
    assert host.tx(1, I2.READ, le(65, 2) + le(1, 2)) == []
    assert [s.params[:2] for s in host.tx(1, I2.PING)] == [le(311, 2)]
    assert host.dev(1).status_return_level == 0


def test_p1_status_return_levels():
    host = P1()
    assert host.tx(2, I1.WRITE, b"\x10\x01") == []
    assert host.tx(2, I1.WRITE, b"\x19\x01") == []
    assert host.read(2, 25, 1) == (0, b"\x01")
    assert host.tx(2, I1.WRITE, b"\x10\x00") == []
    assert host.tx(2, I1.READ, b"\x19\x01") == [] and len(host.tx(2, I1.PING)) == 1


def test_return_delay_time_in_reply_time():
    host = P2()
    assert host.write(1, 9, b"\x00") == 0
    assert host.write(2, 9, b"\x64") == 0  # 100 x 2 us
    ping = dxl2.encode(1, I2.PING)
    ((t1, s1),) = host.send(ping, now=10.0)
    ((t2, s2),) = host.send(dxl2.encode(2, I2.PING), now=20.0)
    reply = len(dxl2.encode_status(1, 0, s1.params))
    assert t1 == pytest.approx(10.0 + len(ping) * BYTE_S + reply * BYTE_S)
    assert t2 == pytest.approx(20.0 + len(ping) * BYTE_S + 200e-6 + reply * BYTE_S)
    assert host.dev(3).return_delay_s == pytest.approx(500e-6)  # the default 250


# -- broadcast, sync and bulk --------------------------------------------------------------

def test_p2_broadcast_rules():
    host = P2(ids=(3, 1, 2))
    assert host.tx(0xFE, I2.WRITE, le(65, 2) + b"\x01") == []
    assert all(d.value("LED") == 1 for d in host.devs)
    assert host.tx(0xFE, I2.READ, le(65, 2) + le(1, 2)) == []
    frames = host.send(dxl2.encode(0xFE, I2.PING), now=5.0)
    assert [f.id for _, f in frames] == [1, 2, 3]
    reply = len(dxl2.encode_status(1, 0, b"123")) * BYTE_S
    t = 5.0 + len(dxl2.encode(0xFE, I2.PING)) * BYTE_S
    for when, _ in frames:
        t += 500e-6 + reply
        assert when == pytest.approx(t)


def test_p2_sync_read_in_list_order_with_serial_timing():
    host = P2()
    for i, d in enumerate(host.devs, 1):
        d.set_present(1000 * i, 0, 0, 120, 30)
    assert host.write(3, 9, b"\x0a") == 0  # 20 us
    request = dxl2.encode(0xFE, I2.SYNC_READ, le(132, 2) + le(4, 2) + bytes([3, 9, 1]))
    frames = host.send(request, now=100.0)
    assert [(f.id, sle(f.params)) for _, f in frames] == [(3, 3000), (1, 1000)]
    reply = 15 * BYTE_S
    first = 100.0 + len(request) * BYTE_S + 20e-6 + reply
    assert frames[0][0] == pytest.approx(first)
    assert frames[1][0] == pytest.approx(first + 500e-6 + reply)


def test_p2_sync_write_and_bulk_write():
    host = P2()
    params = le(102, 2) + le(2, 2) + b"\x01" + le(-10, 2) + b"\x03" + le(30, 2)
    assert host.tx(0xFE, I2.SYNC_WRITE, params) == []
    assert [d.goal_current_raw for d in host.devs] == [-10, 0, 30]
    bulk = b"\x02" + le(65, 2) + le(1, 2) + b"\x01" + b"\x01" + le(102, 2) + le(2, 2) + le(7, 2)
    assert host.tx(0xFE, I2.BULK_WRITE, bulk) == []
    assert host.dev(2).value("LED") == 1 and host.dev(1).goal_current_raw == 7


def test_p2_bulk_read_manual_example():
    host = P2()
    host.dev(1).set_present(0, 0, 0, 119, 30)
    host.dev(2).set_present(0, 0, 0, 120, 36)
    frames = host.send(bytes.fromhex("FFFFFD00 FE 0D00 92 0190000200 0292000100 1A05"))
    assert [(f.id, f.params) for _, f in frames] == [(1, b"\x77\x00"), (2, b"\x24")]


def test_p1_bulk_read_manual_format_and_first_entry_wins():
    host = P1()
    host.dev(2).set_present(128, 0, 0, 120, 30)
    params = bytes([0x00, 2, 1, 30, 2, 2, 36, 1, 2, 43])
    frames = host.tx(0xFE, I1.BULK_READ, params)
    assert [(f.id, f.params) for f in frames] == [(1, le(0, 2)), (2, le(128, 2))]


def test_p1_sync_write_manual_example():
    host = P1(ids=(0, 1))
    assert host.send(bytes.fromhex("FFFF FE 0E 83 1E04 0010005001 0120026003 67")) == []
    assert host.dev(0).value("Goal Position") == 0x010 and host.dev(0).value("Moving Speed") == 0x150
    assert host.dev(1).value("Goal Position") == 0x220 and host.dev(1).value("Moving Speed") == 0x360


@pytest.mark.parametrize("instruction", [I2.FAST_SYNC_READ, I2.FAST_BULK_READ])
def test_p2_fast_reads_are_refused(instruction):
    host = P2()
    if instruction == I2.FAST_SYNC_READ:
        params = le(132, 2) + le(4, 2) + b"\x01\x02"
    else:
        params = b"\x01" + le(132, 2) + le(4, 2)
    assert host.tx(0xFE, instruction, params) == []  # an unknown broadcast: no status
    assert [s.error for s in host.tx(1, instruction, params)] == [INSTRUCTION]


# -- Reg Write / Action, Factory Reset, Reboot, Clear --------------------------------------

def test_reg_write_waits_for_action():
    host = P2()
    assert [s.error for s in host.tx(1, I2.REG_WRITE, le(104, 2) + le(200, 4))] == [0]
    assert host.read(1, 69, 1) == (0, b"\x01") and host.dev(1).goal_velocity_raw == 0
    assert host.tx(0xFE, I2.ACTION) == []
    assert host.read(1, 69, 1) == (0, b"\x00") and host.dev(1).goal_velocity_raw == 200


def test_p2_factory_reset_options():
    host = P2()
    assert host.write(2, 9, b"\x00") == 0
    assert [s.error for s in host.tx(2, I2.FACTORY_RESET, b"\x02")] == [0]  # all but ID and baud
    assert host.dev(2).value("Return Delay Time") == 250 and host.dev(2).baud_bps == BAUD
    assert host.tx(0xFE, I2.FACTORY_RESET, b"\xff") == []  # ignored by FW42+
    assert set(host.bus.devices_by_id) == {1, 2, 3}
    assert [s.error for s in host.tx(3, I2.FACTORY_RESET, b"\x03")] == [RANGE]
    assert [s.id for s in host.tx(3, I2.FACTORY_RESET, b"\x01")] == [3]  # all but ID: back to 57600
    assert set(host.bus.devices_by_id) == {1, 2}
    assert host.devs[2].id == 3 and host.devs[2].baud_bps == 57600


def test_p1_factory_reset_returns_to_id_1_and_57600():
    host = P1(ids=(5,))
    assert [s.id for s in host.tx(5, I1.FACTORY_RESET)] == [5]
    assert host.devs[0].id == 1 and host.bus.devices_by_id == {}


def test_p2_reboot_resets_ram_keeps_eeprom():
    host = P2()
    assert host.write(1, 9, b"\x07") == 0 and host.write(1, 65, b"\x01") == 0
    assert [s.error for s in host.tx(1, I2.REBOOT)] == [0]
    assert host.read(1, 9, 1) == (0, b"\x07") and host.read(1, 65, 1) == (0, b"\x00")


def test_p2_clear_multi_turn():
    host = P2()
    host.dev(1).set_present(5000, 50, 0, 120, 30)
    clear = bytes.fromhex("0144584C22")
    assert [s.error for s in host.tx(1, I2.CLEAR, clear)] == [RESULT_FAIL]  # moving
    host.dev(1).set_present(5000, 0, 0, 120, 30)
    assert [s.error for s in host.tx(1, I2.CLEAR, clear)] == [0]
    assert sle(host.read(1, 132, 4)[1]) == 5000 - 4096


def test_p2_write_that_changes_the_id_is_answered_by_the_old_id():
    host = P2()
    assert [s.id for s in host.tx(3, I2.WRITE, le(7, 2) + b"\x09")] == [3]
    assert set(host.bus.devices_by_id) == {1, 2, 9} and len(host.tx(9, I2.PING)) == 1


# -- hardware errors and shutdown ----------------------------------------------------------

def test_p2_shutdown_latches_until_reboot():
    host = P2()
    assert host.write(2, 64, b"\x01") == 0
    host.dev(2).inject_hardware_error(HardwareError.OVERLOAD)  # in the default Shutdown 0x34
    assert not host.dev(2).torque_enabled
    assert host.read(2, 64, 1) == (0x80, b"\x00")
    assert host.read(2, 70, 1) == (0x80, b"\x20")
    assert host.write(2, 64, b"\x01") == 0x80 | RESULT_FAIL
    host.dev(2).clear_hardware_error()
    assert host.write(2, 64, b"\x01") == 0x80 | RESULT_FAIL  # still latched
    assert [s.error for s in host.tx(2, I2.REBOOT)] == [0x80]  # sent before rebooting
    assert host.read(2, 70, 1) == (0, b"\x00")
    assert host.write(2, 64, b"\x01") == 0 and host.dev(2).torque_enabled
    assert host.read(1, 64, 1) == (0, b"\x00")  # the others were never affected


def test_p2_error_outside_shutdown_mask_alerts_without_shutdown():
    host = P2()
    assert host.write(1, 64, b"\x01") == 0
    host.dev(1).inject_hardware_error(HardwareError.INPUT_VOLTAGE)
    assert host.read(1, 70, 1) == (0x80, b"\x01") and host.dev(1).torque_enabled
    host.dev(1).clear_hardware_error()
    assert host.read(1, 70, 1) == (0, b"\x00")


def test_p2_overheating_detected_from_present_temperature():
    host = P2()
    assert host.write(1, 64, b"\x01") == 0
    host.dev(1).set_present(0, 0, 0, 120, 81)
    assert host.read(1, 70, 1) == (0x80, b"\x04") and not host.dev(1).torque_enabled


def test_p1_shutdown_zeroes_torque_limit_while_the_condition_lasts():
    host = P1()
    assert host.write(1, 24, b"\x01") == 0
    host.dev(1).inject_hardware_error(HardwareError.OVERLOAD)
    assert host.read(1, 34, 2) == (0x20, le(0, 2)) and not host.dev(1).torque_enabled
    assert host.write(1, 34, le(1023, 2)) == 0x20 and host.read(1, 34, 2)[1] == le(0, 2)
    host.dev(1).clear_hardware_error()
    assert host.read(1, 34, 2) == (0, le(0, 2))
    assert host.write(1, 34, le(1023, 2)) == 0 and host.dev(1).torque_enabled


# -- framing on the device side ------------------------------------------------------------

def test_garbage_is_skipped_and_parsing_resyncs():
    host = P2()
    frames = host.send(b"\x00\x13\xff\xff\xfd\x00" + b"\x01\xff" + dxl2.encode(2, I2.PING))
    assert [f.id for _, f in frames] == [2]
    assert host.bus.garbage_bytes > 0
    p1 = P1()
    assert [f.id for f in p1.send(b"\x55\xff\x00" + dxl1.encode(3, I1.PING))] == [3]


def test_trailing_lone_ff_waits_for_more():
    host = P2()
    assert host.send(b"\xff", now=1.0) == []
    assert [f.id for _, f in host.send(dxl2.encode(1, I2.PING)[1:], now=1.0001)] == [1]


def test_p2_byte_gap_over_1_5_ms_drops_the_partial_packet():
    host = P2()
    ping = dxl2.encode(1, I2.PING)
    assert host.send(ping[:6], now=1.0) == []
    assert host.send(ping[6:], now=1.0016) == []
    assert host.bus.gap_drops == 1
    assert host.send(ping[:6], now=2.0) == []
    assert [f.id for _, f in host.send(ping[6:], now=2.0010)] == [1]


def test_p1_has_no_gap_rule():
    host = P1()
    ping = dxl1.encode(1, I1.PING)
    assert host.bus.receive(ping[:3], 1.0) == []
    assert len(host.bus.receive(ping[3:], 1.5)) == 1


def test_indirect_address_maps_data():
    host = P2()
    host.dev(1).set_present(0x12345, 0, 0, 120, 30)
    for n, target in enumerate(range(132, 136)):  # Indirect Address 1..4 -> Present Position
        assert host.write(1, 168 + 2 * n, le(target, 2)) == 0
    for n, target in enumerate(range(116, 120), start=4):  # 5..8 -> Goal Position
        assert host.write(1, 168 + 2 * n, le(target, 2)) == 0
    assert host.read(1, 224, 4) == (0, le(0x12345, 4))
    assert host.write(1, 228, le(2048, 4)) == 0
    assert host.dev(1).goal_position_raw == 2048
    assert host.write(1, 224, b"\x00") == ACCESS  # it stands for a read-only byte


def test_realtime_tick_counts_milliseconds():
    host = P2()
    host.send(dxl2.encode(1, I2.PING), now=3.0)  # the tick starts at the first packet heard
    (status,) = [f for _, f in host.send(dxl2.encode(1, I2.READ, le(120, 2) + le(2, 2)), now=4.234)]
    assert int.from_bytes(status.params, "little") == 1234
