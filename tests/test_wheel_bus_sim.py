"""The simulated CAN bus (bit time, stuffing, arbitration) and the SLCAN adapter's command
set, without a pty."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mobets.firmware_mock.wheels import (
    BoardConfig,
    BusFrame,
    SimulatedBus,
    SlcanAdapter,
    WheelBoard,
)
from mobets.firmware_mock.wheels.canbus import crc15, frame_bits
from mobets.firmware_mock.wheels.slcan import btr_bitrate


class Recorder:
    """A node that only listens, and notes what it heard when."""

    def __init__(self):
        self.seen: list[tuple[float, int]] = []

    def receive(self, frame, now):
        self.seen.append((now, frame[0]))
        return []

    def tick(self, now):
        return []


def test_crc15_and_frame_lengths():
    bits = [(b >> i) & 1 for b in b"123456789" for i in range(7, -1, -1)]
    assert crc15(bits) == 0x059E  # CRC-15/CAN check value
    assert frame_bits(BusFrame(0x000, b"")) == 47 + 6  # 34 dominant bits: six stuff bits
    assert frame_bits(BusFrame(0x000, b"", extended=True)) > frame_bits(BusFrame(0x000, b""))


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_frame_length_is_within_the_stuffing_bounds(arbitration_id, data):
    n = len(data)
    assert 47 + 8 * n <= frame_bits(BusFrame(arbitration_id, data)) <= 47 + 8 * n + (34 + 8 * n - 1) // 4


def test_lowest_identifier_wins_and_frames_take_their_bit_time():
    rec = Recorder()
    bus = SimulatedBus([rec], bitrate=500_000)
    late = BusFrame(0x050, b"\x01")
    bus.queue(BusFrame(0x300, b"\x01\x02"), 0.0)
    bus.queue(BusFrame(0x201, b"\x01\x02"), 0.0)
    bus.queue(late, 1e-6)  # ready while 0x201 is on the wire: beats 0x300 next
    out = bus.run()
    assert [d.frame.arbitration_id for d in out] == [0x201, 0x050, 0x300]
    assert [i for _, i in rec.seen] == [0x201, 0x050, 0x300]
    assert out[0].start == 0.0 and out[0].end == pytest.approx(frame_bits(out[0].frame) / 500_000)
    assert out[1].start == out[0].end and out[2].start == out[1].end


class Answerer(Recorder):
    """Answers 0x100 with 0x101, 1 ms after the frame ends (a slow board's processing)."""

    def receive(self, frame, now):
        super().receive(frame, now)
        return [(now + 1e-3, (0x101, frame[1]))] if frame[0] == 0x100 else []


def _carried(timed: bool) -> list:
    bus = SimulatedBus([Answerer()], bitrate=500_000)
    bus.timed = timed
    bus.queue(BusFrame(0x300, b"\x01\x02"), 0.0)
    bus.queue(BusFrame(0x100, b"\x07"), 0.0)
    bus.queue(BusFrame(0x050, b"\x01"), 1e-6)  # ready while 0x100 is on a timed wire
    return bus.run()


def test_an_untimed_bus_keeps_the_order_and_the_answers_and_drops_the_time():
    timed, untimed = _carried(True), _carried(False)
    order = lambda out: [(d.frame.arbitration_id, d.source) for d in out]  # noqa: E731
    assert order(timed) == [(0x100, -1), (0x050, -1), (0x300, -1), (0x101, 0)]
    assert timed[3].start == pytest.approx(timed[0].end + 1e-3)  # the answer waited out the node's delay
    # untimed, 0x050 is not ready yet when 0x100 ends at once, and the answer is ready then
    assert order(untimed) == [(0x100, -1), (0x101, 0), (0x300, -1), (0x050, -1)]
    assert [(d.start, d.end) for d in untimed] == [(0.0, 0.0)] * 3 + [(1e-6, 1e-6)]


def test_btr_registers_give_python_cans_bitrates():
    assert btr_bitrate(0x00, 0x14) == 1_000_000  # can.BitTiming(8 MHz, brp 1, tseg1 5, tseg2 2)
    assert btr_bitrate(0xC0, 0x3A) == 500_000  # can.BitTiming.from_sample_point(8 MHz, 500k, 75 %)


def test_slcan_adapter_answers_the_lawicel_commands():
    a = SlcanAdapter([Recorder()])
    answers = lambda data: b"".join(d for _, d in a.receive(data, 1.0))  # noqa: E731
    assert answers(b"t0801") == b""  # a partial command waits for its CR
    assert answers(b"00\r") == b"\a"  # complete now, but the channel is closed
    assert answers(b"C\rS6\r\r") == b"\r\r\r" and a.bitrate == 500_000
    assert answers(b"s0014\r") == b"\r" and a.bitrate == 1_000_000  # BTR0 00, BTR1 14 at 8 MHz
    assert answers(b"O\rO\rS8\r") == b"\r\a\a"
    assert answers(b"V\rN\rF\rY\r") == b"V1013\rNMB01\rF00\r\a"
    assert answers(b"t08+1\rt0809\rt80001\rt0801\r") == b"\a\a\a\a"
    assert answers(b"T000000800\r") == b"Z\r"
    assert answers(b"x" * 100) == b"\a"


def test_bus_frames_reach_the_host_only_while_open_and_listen_only_cannot_send(cfg):
    board = WheelBoard(BoardConfig.from_actuator(1, cfg.actuators.wheel))
    a = SlcanAdapter([board])
    assert a.tick(0.0) == []  # the power-on heartbeat goes on the bus, but the channel is closed
    assert a.bus.frames_carried == 1
    a.receive(b"L\rZ1\r", 0.05)
    (when, line), = a.tick(0.1)
    assert line.startswith(b"t7017") and len(line) == 5 + 14 + 4 + 1
    assert when == pytest.approx(0.1 + frame_bits(BusFrame(0x701, bytes.fromhex(line[5:19].decode()))) / 1e6)
    assert [d for _, d in a.receive(b"t08012A\r", 0.15)] == [b"\a"]  # listen-only
