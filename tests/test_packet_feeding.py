"""Lock-step feeds a chunk to the emulated devices a packet at a time (`receive_packet`), so
that what follows a cycle's last setpoint can wait for the other bus. Its claim: the same
replies and the same device state as a byte at a time, for any bytes, garbage included,
and a stop right after the first packet that runs."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mobets.core.config import load_config
from mobets.drivers.protocol import dxl1, dxl2
from mobets.drivers.wheels import frames as wf
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.wheels import BoardConfig, SlcanAdapter, WheelBoard

BAUD = 1_000_000
CODECS = {1: dxl1, 2: dxl2}
LED = {1: 25, 2: 65}
PRESENT_POSITION = {1: 36, 2: 132}
PROPERTY = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _bus(protocol: int) -> DynamixelBus:
    return DynamixelBus(protocol, [Mx64(protocol, i, BAUD) for i in (1, 2, 3)], BAUD)


def _packet(protocol: int, kind: str, servo: int, value: int) -> bytes:
    codec = CODECS[protocol]
    if kind == "ping":
        return codec.encode(servo, 0x01)
    if kind == "read":
        address = PRESENT_POSITION[protocol]
        return codec.encode(servo, 0x02, address.to_bytes(2, "little") + b"\x04\x00" if protocol == 2
                            else bytes([address, 4]))
    led = LED[protocol]
    return codec.encode(servo, 0x03, led.to_bytes(2, "little") + bytes([value & 1]) if protocol == 2
                        else bytes([led, value & 1]))


def _dxl_stream(protocol: int):
    piece = st.one_of(
        st.tuples(st.sampled_from(["ping", "read", "write"]), st.integers(1, 4), st.integers(0, 1))
        .map(lambda t: _packet(protocol, *t)),
        st.binary(min_size=1, max_size=12),  # garbage, a lone header byte among it now and then
    )
    return st.lists(piece, max_size=8).map(b"".join)


def _by_byte(endpoint, data: bytes, now: float) -> list:
    out = []
    for k in range(len(data)):
        out += endpoint.receive(data[k:k + 1], now)
    return out


def _by_packet(endpoint, data: bytes, now: float) -> list:
    out, k = [], 0
    while k < len(data):
        used, replies = endpoint.receive_packet(data[k:], now)
        assert used > 0
        out += replies
        k += used
    return out


def _servo_state(bus: DynamixelBus) -> list:
    return [bytes(d.memory) for d in bus.devices] + [bus.garbage_bytes, bus.gap_drops]


@PROPERTY
@given(protocol=st.sampled_from([1, 2]), data=st.data())
def test_a_packet_at_a_time_is_a_byte_at_a_time_on_the_servo_bus(protocol, data):
    stream = data.draw(_dxl_stream(protocol))
    one, other = _bus(protocol), _bus(protocol)
    assert _by_packet(one, stream, 1.0) == _by_byte(other, stream, 1.0)
    assert _servo_state(one) == _servo_state(other)
    # and what is left half-way through a packet is kept for the next chunk alike
    tail = _packet(protocol, "ping", 2, 0)
    assert _by_packet(one, tail, 1.0) == _by_byte(other, tail, 1.0)


def _status_ids(protocol: int, replies) -> list[int]:
    buf, ids = b"".join(data for _, data in replies), []
    while buf:
        used, frame = CODECS[protocol].decode(buf)
        ids += [frame.id] if frame is not None else []
        buf = buf[used:]
    return ids


@pytest.mark.parametrize("protocol", [1, 2])
def test_the_servo_bus_stops_after_the_first_packet_it_runs(protocol):
    first, second = _packet(protocol, "write", 1, 1), _packet(protocol, "read", 2, 0)
    bus = _bus(protocol)
    used, replies = bus.receive_packet(first + second, 1.0)
    assert used == len(first) and _status_ids(protocol, replies) == [1]  # the write ran; the read has not
    assert bus.devices[0].memory[LED[protocol]] == 1
    used, replies = bus.receive_packet(second, 1.0)
    assert used == len(second) and _status_ids(protocol, replies) == [2]


def _adapter() -> SlcanAdapter:
    wheel = load_config().actuators.wheel
    adapter = SlcanAdapter([WheelBoard(BoardConfig.from_actuator(n, wheel)) for n in (1, 2)], bitrate=1_000_000)
    adapter.receive(b"O\r", 0.0)
    return adapter


def _sync_line(cycle: int) -> bytes:
    sync_id, sync_data = wf.encode_sync(cycle)
    return f"t{sync_id:03X}{len(sync_data)}{sync_data.hex().upper()}\r".encode()


_slcan_stream = st.lists(st.one_of(
    st.integers(0, 255).map(_sync_line),
    st.sampled_from([b"V\r", b"\r", b"S8\r", b"t1"]),
    st.binary(min_size=1, max_size=80),  # garbage, a runaway line past the adapter's limit among it
), max_size=8).map(b"".join)


@PROPERTY
@given(stream=_slcan_stream)
def test_a_packet_at_a_time_is_a_byte_at_a_time_on_the_wheel_adapter(stream):
    one, other = _adapter(), _adapter()
    assert _by_packet(one, stream, 0.01) == _by_byte(other, stream, 0.01)
    assert one.commands == other.commands


def test_the_wheel_adapter_stops_after_the_first_command():
    adapter = _adapter()
    used, _ = adapter.receive_packet(_sync_line(1) + _sync_line(2), 0.01)
    assert used == len(_sync_line(1))
    assert adapter.commands[-1] == _sync_line(1).decode().strip()
