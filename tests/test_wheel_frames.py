"""The wheel-board frame codecs: golden vectors from docs/wheel-protocol.md, round trips,
hostile payloads, and the 32-bit counter's unwrapping."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mobets.drivers.wheels import frames as f
from mobets.drivers.wheels.can_io import from_can_message, to_can_message
from mobets.drivers.wheels.unwrap import CounterUnwrapper, to_signed, wrapped_delta

# --- golden vectors: bytes written out by hand from the tables in docs/wheel-protocol.md --------

GOLDEN = [
    (f.NmtCommand(f.Command.ENABLE, 1), 0x000, bytes([0x01, 0x01])),
    (f.NmtCommand(f.Command.DISABLE, 0), 0x000, bytes([0x02, 0x00])),
    (f.NmtCommand(f.Command.CLEAR_FAULTS, 2), 0x000, bytes([0x03, 0x02])),
    (f.Sync(42), 0x080, bytes([0x2A])),
    (f.Sync(255), 0x080, bytes([0xFF])),
    # 0x1E240 = 123456 ms uptime; version 2 (DRIVE with the latch time)
    (f.Heartbeat(1, f.BoardState.ENABLED, f.Fault.NONE, 123456), 0x701,
     bytes([0x01, 0x00, 0x40, 0xE2, 0x01, 0x00, 0x02])),
    # a version-1 board's: decoded, and refused by configure()
    (f.Heartbeat(2, f.BoardState.FAULT, f.Fault.WATCHDOG | f.Fault.UNDERVOLTAGE, 0xFFFFFFFF, 1), 0x702,
     bytes([0x02, 0x0A, 0xFF, 0xFF, 0xFF, 0xFF, 0x01])),
    # count 0xFFFFFFFE (-2), velocity -12300 = 0xFFCFF4 as i24, cycle 42
    (f.EncoderState(2, 0xFFFFFFFE, -12300, 42), 0x182,
     bytes([0xFE, 0xFF, 0xFF, 0xFF, 0xF4, 0xCF, 0xFF, 0x2A])),
    # count 0x12345678, velocity +76400 = 0x012A70, cycle 0
    (f.EncoderState(1, 0x12345678, 76400, 0), 0x181,
     bytes([0x78, 0x56, 0x34, 0x12, 0x70, 0x2A, 0x01, 0x00])),
    # -1999 mA = 0xF831, ENABLED | CURRENT_LIMITED = 0x05, cycle 42, latched at 51966 us = 0xCAFE
    (f.DriveState(1, -1999, f.StatusFlag.ENABLED | f.StatusFlag.CURRENT_LIMITED, 42, 0xCAFE), 0x281,
     bytes([0x31, 0xF8, 0x05, 0x2A, 0xFE, 0xCA])),
    (f.DriveState(2, 0, f.StatusFlag.NONE, 255, 0xFFFF), 0x282, bytes([0x00, 0x00, 0x00, 0xFF, 0xFF, 0xFF])),
    (f.Setpoint(1, 1500), 0x201, bytes([0xDC, 0x05])),
    (f.Setpoint(1, -1500), 0x201, bytes([0x24, 0xFA])),
    (f.Setpoint(2, 2000), 0x202, bytes([0xD0, 0x07])),  # 1.5 N m at the wheel, k_t 0.025, 30:1
    # watchdog raised, 12.000 V = 0x2EE0
    (f.Status(1, f.Fault.WATCHDOG, f.Fault.WATCHDOG, 12000), 0x081, bytes([0x02, 0x02, 0xE0, 0x2E])),
    (f.Status(2, f.Fault.ENCODER | f.Fault.OVERCURRENT, f.Fault.NONE, 8500), 0x082,
     bytes([0x05, 0x00, 0x34, 0x21])),
    (f.Config(2, 50, 100), 0x602, bytes([0x32, 0x00, 0x64, 0x00])),
    (f.ConfigAck(2, 50, 100), 0x582, bytes([0x32, 0x00, 0x64, 0x00])),
]


@pytest.mark.parametrize(("msg", "arbitration_id", "data"), GOLDEN)
def test_golden_vectors_encode_and_decode(msg, arbitration_id, data):
    assert f.encode(msg) == (arbitration_id, data)
    assert f.decode(arbitration_id, data) == msg


def test_encode_helpers_match_the_golden_vectors():
    assert f.encode_sync(42) == (0x080, b"\x2a")
    assert f.encode_nmt(f.Command.DISABLE) == (0x000, b"\x02\x00")
    assert f.encode_setpoint(1, -1500) == (0x201, b"\x24\xfa")
    assert f.encode_encoder_state(2, 0xFFFFFFFE, -12300, 42) == (0x182, bytes.fromhex("FEFFFFFFF4CFFF2A"))
    assert f.encode_drive_state(1, -1999, f.StatusFlag(5), 42, 0xCAFE) == (0x281, bytes.fromhex("31F8052AFECA"))
    assert f.encode_status(1, f.Fault.WATCHDOG, f.Fault.WATCHDOG, 12000) == (0x081, bytes.fromhex("0202E02E"))
    assert f.encode_config(2, 50, 100) == (0x602, bytes.fromhex("32006400"))
    assert f.encode_config_ack(2, 50, 100) == (0x582, bytes.fromhex("32006400"))
    assert f.encode_heartbeat(1, f.BoardState.ENABLED, f.Fault.NONE, 123456) == (
        0x701, bytes.fromhex("010040E2010002"))


def test_config_and_its_ack_are_different_messages():
    assert f.decode(0x602, b"\x32\x00\x64\x00") != f.decode(0x582, b"\x32\x00\x64\x00")
    assert type(f.decode(0x582, b"\x32\x00\x64\x00")) is f.ConfigAck


# --- malformed and foreign frames ------------------------------------------------------------

@pytest.mark.parametrize(("arbitration_id", "data", "why"), [
    (0x080, b"", "SYNC without its cycle byte"),
    (0x080, b"\x01\x02", "SYNC too long"),
    (0x181, bytes(7), "ENCODER short"),
    (0x181, bytes(9), "more than 8 bytes"),
    (0x281, b"\x00\x00\x08\x00\x00\x00", "DRIVE reserved flag bit 3"),
    (0x281, b"\x00\x00\x01\x00", "DRIVE without its latch time (protocol 1)"),
    (0x081, b"\x20\x00\x00\x00", "STATUS reserved fault bit 5"),
    (0x081, b"\x01\x02\x00\x00", "STATUS raised outside faults"),
    (0x000, b"\x04\x01", "unknown NMT command"),
    (0x000, b"\x01\x80", "NMT node 128"),
    (0x701, b"\x03\x00\x00\x00\x00\x00\x01", "unknown board state"),
    (0x701, b"\x00\x40\x00\x00\x00\x00\x01", "heartbeat reserved fault bit"),
    (0x601, b"\x00\x00\x64\x00", "a zero watchdog"),
    (0x201, b"\x00", "SETPOINT one byte"),
])
def test_malformed_payloads_raise_malformed(arbitration_id, data, why):
    with pytest.raises(f.MalformedFrame):
        f.decode(arbitration_id, data)


@pytest.mark.parametrize("arbitration_id", [0x001, 0x07F, 0x100, 0x123, 0x180, 0x200, 0x300, 0x380, 0x480,
                                            0x500, 0x580, 0x600, 0x700, 0x800, 0x1FFFFFFF, -1])
def test_foreign_identifiers_raise_unknown(arbitration_id):
    with pytest.raises(f.UnknownFrame):
        f.decode(arbitration_id, b"\x00\x00")


def test_errors_are_value_errors_that_say_which_frame():
    with pytest.raises(ValueError, match="0x181"):
        f.decode(0x181, b"\x01")


def test_encoding_out_of_range_values_is_refused():
    for build in (lambda: f.Sync(256), lambda: f.Setpoint(1, 40000), lambda: f.Setpoint(0, 1),
                  lambda: f.EncoderState(1, 1 << 32, 0, 0), lambda: f.EncoderState(1, 0, 1 << 23, 0),
                  lambda: f.DriveState(1, 0, 0x08, 0, 0), lambda: f.DriveState(1, 0, 0, 0, 0x10000), lambda: f.Config(1, 0, 100),
                  lambda: f.Status(1, 0, f.Fault.WATCHDOG, 0), lambda: f.NmtCommand(9, 1)):
        with pytest.raises(ValueError):
            build()


def test_can_message_helpers():
    msg = to_can_message((0x182, b"\x01\x02"))
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (0x182, b"\x01\x02", False)
    assert from_can_message(msg) == (0x182, b"\x01\x02")
    for other in (can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=True),
                  can.Message(arbitration_id=0x80, is_remote_frame=True, dlc=1, is_extended_id=False)):
        with pytest.raises(f.UnknownFrame):
            from_can_message(other)


# --- round trips and hostile payloads ----------------------------------------------------------

nodes = st.integers(1, f.MAX_NODE)
u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)
faults = st.integers(0, f.FAULT_BITS).map(f.Fault)


@st.composite
def statuses(draw):
    active = draw(faults)
    raised = f.Fault(draw(st.integers(0, f.FAULT_BITS)) & active)
    return f.Status(draw(nodes), active, raised, draw(u16))


messages = st.one_of(
    st.builds(f.NmtCommand, st.sampled_from(list(f.Command)), st.integers(0, f.MAX_NODE)),
    st.builds(f.Sync, u8),
    statuses(),
    st.builds(f.EncoderState, nodes, u32, st.integers(*f.I24_RANGE), u8),
    st.builds(f.DriveState, nodes, st.integers(*f.I16_RANGE),
              st.integers(0, f.STATUS_FLAG_BITS).map(f.StatusFlag), u8, u16),
    st.builds(f.Setpoint, nodes, st.integers(*f.I16_RANGE)),
    st.builds(f.Config, nodes, st.integers(1, 0xFFFF), u16),
    st.builds(f.ConfigAck, nodes, st.integers(1, 0xFFFF), u16),
    st.builds(f.Heartbeat, nodes, st.sampled_from(list(f.BoardState)), faults, u32, u8),
)


@given(messages)
def test_every_message_round_trips(msg):
    arbitration_id, data = f.encode(msg)
    assert 0 <= arbitration_id <= f.MAX_STANDARD_ID and len(data) <= f.MAX_DLC
    assert f.decode(arbitration_id, data) == msg


def _decodes_faithfully(arbitration_id: int, data: bytes) -> None:
    """Either a typed refusal, or a message that is exactly these bytes."""
    try:
        msg = f.decode(arbitration_id, data)
    except f.FrameError:
        return
    assert f.encode(msg) == (arbitration_id, data)


our_ids = st.sampled_from([0x000, 0x080, 0x081, 0x0FF, 0x182, 0x201, 0x27F, 0x281, 0x582, 0x601, 0x77F])


@settings(max_examples=400)
@given(st.one_of(our_ids, st.integers(0, 0x7FF)), st.binary(max_size=8))
def test_random_payloads_raise_typed_errors_or_decode_faithfully(arbitration_id, data):
    _decodes_faithfully(arbitration_id, data)


@settings(max_examples=300)
@given(messages, st.data())
def test_corrupted_frames_never_decode_wrongly(msg, data):
    arbitration_id, payload = f.encode(msg)
    payload = bytearray(payload)
    corruption = data.draw(st.sampled_from(["flip", "truncate", "extend", "id"]))
    if corruption == "flip" and payload:
        bit = data.draw(st.integers(0, 8 * len(payload) - 1))
        payload[bit // 8] ^= 1 << (bit % 8)
    elif corruption == "truncate":
        payload = payload[: data.draw(st.integers(0, max(0, len(payload) - 1)))]
    elif corruption == "extend":
        payload += data.draw(st.binary(min_size=1, max_size=9))
    else:
        arbitration_id ^= 1 << data.draw(st.integers(0, 10))
    _decodes_faithfully(arbitration_id, bytes(payload))


def test_a_length_change_is_always_refused():
    for msg, arbitration_id, data in GOLDEN:
        for wrong in (data[:-1], data + b"\x00"):
            with pytest.raises(f.MalformedFrame):
                f.decode(arbitration_id, wrong)


# --- unwrapping the 32-bit counter ------------------------------------------------------------------

def test_unwrap_across_the_wrap_both_ways():
    u = CounterUnwrapper()
    assert u.update(0xFFFFFFFE) == -2  # the first reading starts at the counter read as signed
    assert u.update(0x00000001) == 1  # forward through the wrap: +3
    assert u.update(0xFFFFFFFB) == -5  # back through it: -6
    assert u.update(0x7FFFFFF0) == 0x7FFFFFF0  # a big step forward, still under 2^31
    assert u.update(0x80000010) == 0x80000010  # past the signed limit: the count goes on growing
    assert to_signed(0x80000000) == -(1 << 31) and to_signed(0x7FFFFFFF) == (1 << 31) - 1


def test_wrapped_delta_examples():
    assert wrapped_delta(0xFFFFFFFF, 0) == 1
    assert wrapped_delta(0, 0xFFFFFFFF) == -1
    assert wrapped_delta(0x7FFFFFF0, 0x80000010) == 0x20
    assert wrapped_delta(5, 5) == 0


@given(u32, st.lists(st.integers(-(1 << 31), (1 << 31) - 1), max_size=50))
def test_unwrapping_recovers_the_true_count(start_raw, steps):
    u = CounterUnwrapper()
    true = to_signed(start_raw)
    assert u.update(start_raw) == true
    for step in steps:
        true += step
        assert u.update(true & 0xFFFFFFFF) == true


@given(st.integers(-(1 << 40), 1 << 40), st.integers(-(1 << 31), (1 << 31) - 1))
def test_wrapped_delta_is_the_step_modulo_the_counter(base, step):
    assert wrapped_delta(base & 0xFFFFFFFF, (base + step) & 0xFFFFFFFF) == step


@given(st.integers(-(1 << 31), (1 << 31) - 1), st.integers(1, 2000), st.sampled_from([1, -1]))
def test_steady_rotation_through_the_wrap_in_either_direction(start, steps, direction):
    """A wheel turning steadily, read every period, crosses the wrap as if there were none."""
    stride = 7919 * direction
    u = CounterUnwrapper()
    u.update(start & 0xFFFFFFFF)
    for k in range(1, steps + 1):
        assert u.update((start + k * stride) & 0xFFFFFFFF) == start + k * stride
