"""The Dynamixel framing codecs against the ROBOTIS e-manual's own packets, both ways.

Golden vectors are copied from emanual docs/en/dxl/protocol2.md and protocol1.md (their
example tables). An independent bitwise CRC and stuffing implementation, written here and
nowhere else, guards against a bug that dxl2 and the emulator would share.
"""

from __future__ import annotations

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from mobets.drivers.protocol import dxl1, dxl2


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# (name, packet, id, instruction, params, error) -- error None for instruction packets.
P2_GOLDEN = [
    ("ping", "FFFFFD00 01 0300 01 194E", 0x01, 0x01, "", None),
    ("ping status", "FFFFFD00 01 0700 55 00 060426 655D", 0x01, 0x55, "060426", 0),
    ("broadcast ping", "FFFFFD00 FE 0300 01 3142", 0xFE, 0x01, "", None),
    ("broadcast ping status id 2", "FFFFFD00 02 0700 55 00 060426 6F6D", 0x02, 0x55, "060426", 0),
    ("read", "FFFFFD00 01 0700 02 84000400 1D15", 0x01, 0x02, "84000400", None),
    ("read status", "FFFFFD00 01 0800 55 00 A6000000 8CC0", 0x01, 0x55, "A6000000", 0),
    ("write", "FFFFFD00 01 0900 03 7400 00020000 CA89", 0x01, 0x03, "740000020000", None),
    ("write status", "FFFFFD00 01 0400 55 00 A10C", 0x01, 0x55, "", 0),
    ("reg write", "FFFFFD00 01 0900 04 6800 C8000000 AE8E", 0x01, 0x04, "6800C8000000", None),
    ("action", "FFFFFD00 01 0300 05 02CE", 0x01, 0x05, "", None),
    ("factory reset", "FFFFFD00 01 0400 06 01 A1E6", 0x01, 0x06, "01", None),
    ("reboot", "FFFFFD00 01 0300 08 2F4E", 0x01, 0x08, "", None),
    ("clear", "FFFFFD00 01 0800 10 0144584C22 B1DC", 0x01, 0x10, "0144584C22", None),
    ("control table backup", "FFFFFD00 01 0800 20 014354524C 16F5", 0x01, 0x20, "014354524C", None),
    ("sync read", "FFFFFD00 FE 0900 82 84000400 0102 CEFA", 0xFE, 0x82, "840004000102", None),
    ("sync read status id 2", "FFFFFD00 02 0800 55 00 1F080000 BABE", 0x02, 0x55, "1F080000", 0),
    ("sync write", "FFFFFD00 FE 1100 83 7400 0400 01 96000000 02 AA000000 8287", 0xFE, 0x83,
     "74000400019600000002AA000000", None),
    ("fast sync read", "FFFFFD00 FE 0A00 8A 84000400 030704 20F2", 0xFE, 0x8A, "84000400030704", None),
    ("fast sync read status", "FFFFFD00 FE 1900 55 00 03A6000000 8408 00 071F080000 16CA 00 04FF030000 D19E",
     0xFE, 0x55, "03A6000000840800071F08000016CA0004FF030000", 0),
    ("bulk read", "FFFFFD00 FE 0D00 92 0190000200 0292000100 1A05", 0xFE, 0x92, "01900002000292000100", None),
    ("bulk read status id 1", "FFFFFD00 01 0600 55 00 7700 C369", 0x01, 0x55, "7700", 0),
    ("bulk read status id 2", "FFFFFD00 02 0500 55 00 24 8BA9", 0x02, 0x55, "24", 0),
    ("bulk write", "FFFFFD00 FE 1000 93 0120000200A000 021F00010050 B768", 0xFE, 0x93,
     "0120000200A000021F00010050", None),
    # The e-manual prints CRC 20 F2 here (copied from the Fast Sync Read example); the real
    # CRC is DA 2D, which is also what the SDK emits (docs/protocol-facts.md §1).
    ("fast bulk read", "FFFFFD00 FE 1200 9A 0384000400 077C000200 0492000100 DA2D", 0xFE, 0x9A,
     "0384000400077C0002000492000100", None),
    ("fast bulk read status", "FFFFFD00 FE 1400 55 00 03A6000000 67A4 00 07A501 2474 00 041F D9C1",
     0xFE, 0x55, "03A600000067A40007A501247400041F", 0),
]

P1_GOLDEN = [
    ("checksum example", "FFFF 01 05 03 0C64AA DC", 0x01, 0x03, "0C64AA"),
    ("ping", "FFFF 01 02 01 FB", 0x01, 0x01, ""),
    ("ping status", "FFFF 01 02 00 FC", 0x01, 0x00, ""),
    ("read", "FFFF 01 04 02 2B01 CC", 0x01, 0x02, "2B01"),
    ("read status", "FFFF 01 03 00 20 DB", 0x01, 0x00, "20"),
    ("write", "FFFF FE 04 03 0301 F6", 0xFE, 0x03, "0301"),
    ("reg write", "FFFF 01 05 04 1EF401 E2", 0x01, 0x04, "1EF401"),
    ("reg write status", "FFFF 01 02 00 FC", 0x01, 0x00, ""),
    ("action", "FFFF FE 02 05 FA", 0xFE, 0x05, ""),
    ("factory reset", "FFFF 00 02 06 F7", 0x00, 0x06, ""),
    ("factory reset status", "FFFF 00 02 00 FD", 0x00, 0x00, ""),
    ("sync write", "FFFF FE 0E 83 1E04 0010005001 0120026003 67", 0xFE, 0x83, "1E0400100050010120026003"),
    ("bulk read", "FFFF FE 09 92 00 02011E 020224 1D", 0xFE, 0x92, "0002011E020224"),
    ("bulk read status id 1", "FFFF 01 04 00 0080 7A", 0x01, 0x00, "0080"),
    ("bulk read status id 2", "FFFF 02 04 00 0080 79", 0x02, 0x00, "0080"),
    ("error status (overload + overheating)", "FFFF 01 02 24 D8", 0x01, 0x24, ""),
]


@pytest.mark.parametrize("name, packet, id, instruction, params, error", P2_GOLDEN, ids=[g[0] for g in P2_GOLDEN])
def test_p2_golden_vectors_encode_and_decode(name, packet, id, instruction, params, error):
    raw, params = h(packet), h(params)
    assert dxl2.encode(id, instruction, params, error) == raw
    used, frame = dxl2.decode(raw)
    assert used == len(raw)
    assert frame == dxl2.Frame(id, instruction, params, error, True)


def test_p2_manual_fast_bulk_read_crc_is_the_documented_misprint():
    printed = h("FFFFFD00 FE 1200 9A 0384000400 077C000200 0492000100 20F2")
    used, frame = dxl2.decode(printed)
    assert used == len(printed) and frame is not None and not frame.crc_ok


@pytest.mark.parametrize("status", ["fast sync read status", "fast bulk read status"])
def test_p2_fast_status_embeds_running_crcs(status):
    """Each device's CRC in a fast status is the CRC of every byte before it."""
    raw = h(next(g[1] for g in P2_GOLDEN if g[0] == status))
    lengths = [4, 4, 4] if status.startswith("fast sync") else [4, 2, 1]
    at = 8  # ERR1
    for n in lengths[:-1]:
        at += 2 + n  # ERR, ID, data
        assert raw[at] | raw[at + 1] << 8 == dxl2.crc16(raw[:at])
        at += 2
    assert raw[at + 2 + lengths[-1]:] == raw[-2:]


@pytest.mark.parametrize("name, packet, id, code, params", P1_GOLDEN, ids=[g[0] for g in P1_GOLDEN])
def test_p1_golden_vectors_encode_and_decode(name, packet, id, code, params):
    raw, params = h(packet), h(params)
    assert dxl1.encode(id, code, params) == raw
    assert dxl1.decode(raw) == (len(raw), dxl1.Frame(id, code, params, True))


def test_p1_bad_checksum_is_reported_not_hidden():
    raw = bytearray(h("FFFF 01 04 02 2B01 CC"))
    raw[-1] ^= 0x01
    used, frame = dxl1.decode(bytes(raw))
    assert used == len(raw) and frame is not None and not frame.checksum_ok


# -- independent references, written only here ------------------------------------------

def ref_crc16(data: bytes) -> int:
    """CRC-16/BUYPASS bit by bit: poly 0x8005, MSB first, init 0, no reflection, no xorout."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def ref_stuff(body: bytes) -> bytes:
    out = bytearray()
    for byte in body:
        out.append(byte)
        if out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def ref_packet(id: int, instruction: int, params: bytes) -> bytes:
    body = ref_stuff(bytes([instruction]) + params)
    length = len(body) + 2
    head = b"\xff\xff\xfd\x00" + bytes([id, length & 0xFF, length >> 8]) + body
    crc = ref_crc16(head)
    return head + bytes([crc & 0xFF, crc >> 8])


def test_crc_check_value():
    assert dxl2.crc16(b"123456789") == 0xFEE8
    assert ref_crc16(b"123456789") == 0xFEE8


@given(st.binary(max_size=300))
def test_crc_matches_bitwise_reference(data):
    assert dxl2.crc16(data) == ref_crc16(data)


@given(st.binary(max_size=64))
def test_crc_matches_the_sdk_table(data):
    from dynamixel_sdk import PacketHandler
    assert dxl2.crc16(data) == PacketHandler(2.0).updateCRC(0, list(data), len(data))


def test_stuffing_adds_fd_and_length_counts_it():
    packet = dxl2.encode(1, dxl2.Instruction.WRITE, h("7400 FFFFFD00"))
    assert packet[7:].startswith(h("03 7400 FFFFFDFD 00"))
    assert packet[5] | packet[6] << 8 == 10  # INST + 2 address + 5 stuffed data + CRC
    assert len(packet) == 7 + 10
    assert packet == ref_packet(1, 0x03, h("7400 FFFFFD00"))
    assert dxl2.decode(packet) == (len(packet), dxl2.Frame(1, 0x03, h("7400 FFFFFD00")))


_stuffy = st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x01]), max_size=40).map(bytes)


@given(_stuffy)
def test_stuffing_matches_reference_and_inverts(body):
    assert dxl2.stuff(body) == ref_stuff(body)
    assert dxl2.unstuff(dxl2.stuff(body)) == body


_params = st.one_of(_stuffy, st.binary(max_size=200))


@given(st.integers(0, 0xFF), st.integers(0, 0xFF).filter(lambda i: i != dxl2.STATUS), _params)
def test_p2_encode_matches_reference_and_round_trips(id, instruction, params):
    packet = dxl2.encode(id, instruction, params)
    assert packet == ref_packet(id, instruction, params)
    assert dxl2.decode(packet) == (len(packet), dxl2.Frame(id, instruction, params))


@given(st.integers(0, 0xFF), st.integers(0, 0xFF), _params)
def test_p2_status_round_trips(id, error, params):
    packet = dxl2.encode_status(id, error, params)
    assert dxl2.decode(packet) == (len(packet), dxl2.Frame(id, dxl2.STATUS, params, error))


@given(st.integers(0, 0xFE), st.integers(0, 0xFF), st.binary(max_size=253))  # ID FF makes FF FF FF: noise
def test_p1_round_trips(id, code, params):
    packet = dxl1.encode(id, code, params)
    assert dxl1.decode(packet) == (len(packet), dxl1.Frame(id, code, params))


# -- robustness: random input, truncation, corruption, garbage --------------------------

def p2_could_grow(buf: bytes) -> bool:
    """Whether more bytes could still turn buf into a packet starting at buf[0]."""
    if len(buf) < 4:
        return dxl2.HEADER.startswith(buf)
    if not buf.startswith(dxl2.HEADER):
        return False
    if len(buf) < 7:
        return True
    length = buf[5] | buf[6] << 8
    return 3 <= length <= dxl2.MAX_LENGTH and len(buf) < 7 + length


def p1_could_grow(buf: bytes) -> bool:
    if len(buf) < 2:
        return buf in (b"", b"\xff")
    if not buf.startswith(dxl1.HEADER) or (len(buf) >= 3 and buf[2] == 0xFF):
        return False
    return len(buf) < 5 or (buf[3] >= 2 and len(buf) < 4 + buf[3])


def drain(codec, buf: bytes) -> tuple[list, bytes]:
    """Decode a stream to the end: its frames, and what is left waiting for more."""
    frames = []
    for _ in range(len(buf) + 1):
        used, frame = codec.decode(buf)
        assert 0 <= used <= len(buf)
        if used == 0:
            return frames, buf
        if frame is not None:
            frames.append(frame)
        buf = buf[used:]
    raise AssertionError("decode made no progress")


@settings(max_examples=300)
@given(st.one_of(st.binary(max_size=64),
                st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x03, 0x01]), max_size=64).map(bytes)))
def test_decoders_never_raise_and_wait_only_for_a_possible_packet(buf):
    for codec, could_grow in ((dxl2, p2_could_grow), (dxl1, p1_could_grow)):
        used, frame = codec.decode(buf)
        assert 0 <= used <= len(buf)
        if used == 0:
            assert frame is None and could_grow(buf)
        _, left = drain(codec, buf)
        assert could_grow(left)


_packets2 = st.builds(dxl2.encode, st.integers(0, 0xFD), st.integers(0, 0xFF).filter(lambda i: i != 0x55),
                      st.one_of(_stuffy, st.binary(max_size=40)))
_packets1 = st.builds(dxl1.encode, st.integers(0, 0xFD), st.integers(0, 0xFF), st.binary(max_size=40))


@given(_packets2, st.data())
def test_p2_truncated_packet_waits_for_the_rest(packet, data):
    cut = data.draw(st.integers(0, len(packet) - 1))
    assert dxl2.decode(packet[:cut]) == (0, None)


@given(_packets1, st.data())
def test_p1_truncated_packet_waits_for_the_rest(packet, data):
    cut = data.draw(st.integers(0, len(packet) - 1))
    assert dxl1.decode(packet[:cut]) == (0, None)


@settings(max_examples=300)
@given(_packets2, st.data())
def test_p2_single_corrupted_byte_never_passes_crc_as_another_packet(packet, data):
    at = data.draw(st.integers(0, len(packet) - 1))
    flip = data.draw(st.integers(1, 0xFF))
    bad = bytearray(packet)
    bad[at] ^= flip
    original = dxl2.decode(packet)[1]
    frames, _ = drain(dxl2, bytes(bad))
    assert all(f == original for f in frames if f.crc_ok)


@settings(max_examples=300)
@given(_packets1, st.data())
def test_p1_single_corrupted_byte_fails_the_checksum(packet, data):
    at = data.draw(st.integers(2, len(packet) - 1).filter(lambda i: i != 3))  # not LEN: it moves the checksum
    bad = bytearray(packet)
    bad[at] ^= data.draw(st.integers(1, 0xFF))
    assume(bad[2] != 0xFF)  # an ID of FF makes FF FF FF, a different (noise) case
    used, frame = dxl1.decode(bytes(bad))
    assert frame is not None and not frame.checksum_ok and used == len(packet)


@given(st.binary(max_size=40).map(lambda b: b.replace(b"\xff", b"")), _packets2)
def test_p2_garbage_prefix_is_skipped(garbage, packet):
    frames, left = drain(dxl2, garbage + packet)
    assert frames == [dxl2.decode(packet)[1]] and left == b""


@given(st.binary(max_size=40).map(lambda b: b.replace(b"\xff", b"")), _packets1)
def test_p1_garbage_prefix_is_skipped(garbage, packet):
    assume(packet[2] != 0xFF)
    frames, left = drain(dxl1, garbage + packet)
    assert frames == [dxl1.decode(packet)[1]] and left == b""


@given(st.binary(max_size=40), _packets2, st.binary(max_size=40))
def test_p2_any_garbage_around_a_packet_never_yields_a_false_good_frame(before, packet, after):
    original = dxl2.decode(packet)[1]
    frames, _ = drain(dxl2, before + packet + after)
    assert all(f == original for f in frames if f.crc_ok)
