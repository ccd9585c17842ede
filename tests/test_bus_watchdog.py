"""The MX-64(2.0) Bus Watchdog(98) as the e-manual describes it, on the emulated servo and
through the bus: a servo whose host stops talking stops by itself."""

from __future__ import annotations

from mobets.drivers.protocol import dxl2
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.dynamixel.errors import InstructionFault

GOAL_CURRENT, BUS_WATCHDOG, TORQUE_ENABLE = 102, 98, 64


def armed(units: int = 5, goal: int = 300) -> Mx64:
    servo = Mx64(2, 1)
    assert servo.write(BUS_WATCHDOG, bytes([units])) is None
    assert servo.write(TORQUE_ENABLE, b"\x01") is None
    assert servo.write(GOAL_CURRENT, goal.to_bytes(2, "little", signed=True)) is None
    servo.heard_instruction(0.0)  # the last write's packet
    servo.realtime_tick(0.0)
    return servo


def test_silence_past_the_watchdog_stops_the_servo_and_reads_minus_one():
    servo = armed(units=5)  # 100 ms
    servo.realtime_tick(0.099)
    assert not servo.bus_watchdog_tripped and servo.goal_current_raw == 300
    servo.realtime_tick(0.101)
    assert servo.bus_watchdog_tripped and servo.value("Bus Watchdog") == -1
    assert servo.goal_current_raw == 0  # stopped
    # the Goal values are read-only now: a write answers Data Range Error
    assert servo.write(GOAL_CURRENT, (200).to_bytes(2, "little", signed=True)) is InstructionFault.RANGE
    assert servo.write(BUS_WATCHDOG, b"\x00") is None  # 0 clears the error
    assert not servo.bus_watchdog_tripped
    assert servo.write(GOAL_CURRENT, (200).to_bytes(2, "little", signed=True)) is None


def test_instructions_keep_it_fed_and_torque_off_is_not_watched():
    servo = armed(units=5)
    for k in range(1, 20):  # an instruction every 50 ms for ~1 s
        servo.heard_instruction(0.05 * k)
        servo.realtime_tick(0.05 * k)
    assert not servo.bus_watchdog_tripped
    assert servo.write(TORQUE_ENABLE, b"\x00") is None
    servo.realtime_tick(5.0)
    assert not servo.bus_watchdog_tripped  # watched only while torque is on
    assert servo.write(TORQUE_ENABLE, b"\x01") is None
    servo.realtime_tick(5.05)  # the interval starts when the watch does
    assert not servo.bus_watchdog_tripped


def test_zero_is_off_and_protocol_one_has_no_watchdog():
    off = armed(units=0)
    off.realtime_tick(100.0)
    assert not off.bus_watchdog_tripped and off.goal_current_raw == 300
    p1 = Mx64(1, 1)
    p1.realtime_tick(0.0)
    p1.realtime_tick(100.0)
    assert not p1.bus_watchdog_tripped


def test_through_the_bus_any_good_instruction_feeds_it_and_a_corrupted_one_does_not():
    servo = Mx64(2, 1, 1_000_000)
    bus = DynamixelBus(2, [servo], 1_000_000)
    write = lambda address, data: dxl2.encode(1, dxl2.Instruction.WRITE, bytes([address, 0]) + data)  # noqa: E731
    for packet in (write(BUS_WATCHDOG, b"\x05"), write(TORQUE_ENABLE, b"\x01")):
        bus.receive(packet, 0.0)
    ping_other = dxl2.encode(7, dxl2.Instruction.PING, b"")  # to another ID: it still counts
    bus.receive(ping_other, 0.08)
    bus.tick(0.17)
    assert not servo.bus_watchdog_tripped
    corrupted = bytearray(ping_other)
    corrupted[-1] ^= 0xFF
    bus.receive(bytes(corrupted), 0.2)
    bus.tick(0.19 + 0.08)  # 110 ms after the last good instruction
    assert servo.bus_watchdog_tripped
