"""Dynamixel Protocol 2.0 framing (ROBOTIS e-manual, "Protocol 2.0").

    FF FF FD 00 | ID | LEN_L LEN_H | INST | (ERR) | PARAMS... | CRC_L CRC_H

LENGTH counts INST, ERR (status only), the params and the CRC, after byte stuffing. The
CRC-16 (poly 0x8005, init 0, no reflection) covers everything from the first FF to the
last param, as sent (stuffed). Stuffing applies to INST..PARAMS: every FF FF FD there is
followed by an extra FD.

`decode` follows the streaming contract of pymodbus' framers: it returns (used, frame).
used == 0 means "need more bytes"; used > 0 with frame None means those bytes were
garbage before a header, or a frame that cannot be one, and are to be dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC
STATUS = 0x55
MAX_LENGTH = 1024  # the SDK's buffer; longer LENGTH fields are corruption
_PREFIX = 7  # header(4) + id(1) + length(2)


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    CONTROL_TABLE_BACKUP = 0x20
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class ErrorNumber(IntEnum):
    """The low 7 bits of a status packet's ERR byte."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


ALERT = 0x80  # ERR bit 7: a hardware error, detailed in Hardware Error Status


@dataclass(frozen=True)
class Frame:
    """One decoded packet. `error` is None for an instruction packet."""

    id: int
    instruction: int
    params: bytes
    error: int | None = None
    crc_ok: bool = True

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Add an FD after every FF FF FD in INST..PARAMS."""
    return bytes(body).replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(body: bytes) -> bytes:
    """Remove the FD that follows every FF FF FD FD (the inverse of stuff)."""
    return bytes(body).replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def encode(id: int, instruction: int, params: bytes = b"", error: int | None = None) -> bytes:
    """An instruction packet, or a status packet when error is given."""
    if not 0 <= id <= 0xFF:
        raise ValueError(f"packet ID {id} is not a byte")
    body = bytes([instruction]) + (bytes([error]) if error is not None else b"") + bytes(params)
    body = stuff(body)
    length = len(body) + 2
    packet = HEADER + bytes([id, length & 0xFF, length >> 8]) + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def encode_status(id: int, error: int, params: bytes = b"") -> bytes:
    return encode(id, STATUS, params, error)


def _find_header(buf: bytes, start: int = 0) -> int:
    return buf.find(HEADER, start)


def decode(buf: bytes | bytearray) -> tuple[int, Frame | None]:
    """(used, frame) from the front of buf; see the module docstring."""
    buf = bytes(buf)
    at = _find_header(buf)
    if at < 0:
        # Keep a tail that may be the start of a header.
        keep = next((k for k in (3, 2, 1) if k <= len(buf) and HEADER.startswith(buf[-k:])), 0)
        return len(buf) - keep, None
    if at > 0:
        return at, None
    if len(buf) < _PREFIX:
        return 0, None
    length = buf[5] | buf[6] << 8
    if length < 3 or length > MAX_LENGTH:
        return 1, None  # not a packet: hunt for the next header
    total = _PREFIX + length
    if len(buf) < total:
        return 0, None
    raw = buf[:total]
    crc_ok = crc16(raw[:-2]) == (raw[-2] | raw[-1] << 8)
    body = unstuff(raw[_PREFIX:-2])
    instruction = body[0]
    if instruction == STATUS:
        if len(body) < 2:
            return total, None
        return total, Frame(raw[4], instruction, body[2:], body[1], crc_ok)
    return total, Frame(raw[4], instruction, body[1:], None, crc_ok)
