"""Dynamixel Protocol 1.0 framing (ROBOTIS e-manual, "Protocol 1.0").

    FF FF | ID | LEN | INST or ERR | PARAMS... | CHECKSUM

LEN = number of params + 2; CHECKSUM = ~(ID + LEN + INST/ERR + sum(params)) & 0xFF.
Instruction and status packets share the layout, so the caller says which it expects.
No byte stuffing. `decode` has the same (used, frame) contract as dxl2.decode.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag

HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE
MAX_ID = 0xFD
MAX_LENGTH = 250  # the SDK's buffer


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    SYNC_WRITE = 0x83
    BULK_READ = 0x92


class ErrorBit(IntFlag):
    """A status packet's ERR byte: one bit per condition."""

    INPUT_VOLTAGE = 0x01
    ANGLE_LIMIT = 0x02
    OVERHEATING = 0x04
    RANGE = 0x08
    CHECKSUM = 0x10
    OVERLOAD = 0x20
    INSTRUCTION = 0x40


@dataclass(frozen=True)
class Frame:
    id: int
    code: int  # the instruction, or the error byte of a status packet
    params: bytes
    checksum_ok: bool = True


def checksum(id: int, length: int, code: int, params: bytes) -> int:
    return ~(id + length + code + sum(params)) & 0xFF


def encode(id: int, code: int, params: bytes = b"") -> bytes:
    """An instruction packet (code = instruction) or a status packet (code = error byte)."""
    if not 0 <= id <= 0xFF:
        raise ValueError(f"packet ID {id} is not a byte")
    params = bytes(params)
    length = len(params) + 2
    if length > 0xFF:
        raise ValueError(f"{len(params)} params do not fit a Protocol 1.0 packet")
    return HEADER + bytes([id, length, code]) + params + bytes([checksum(id, length, code, params)])


def decode(buf: bytes | bytearray) -> tuple[int, Frame | None]:
    buf = bytes(buf)
    at = buf.find(HEADER)
    if at < 0:
        return (len(buf) - 1, None) if buf.endswith(b"\xff") else (len(buf), None)
    if at > 0:
        return at, None
    # FF FF FF ...: the first FF is noise, the packet starts one later.
    if len(buf) >= 3 and buf[2] == 0xFF:
        return 1, None
    if len(buf) < 5:
        return 0, None
    id, length = buf[2], buf[3]
    if length < 2:
        return 1, None
    total = 4 + length
    if len(buf) < total:
        return 0, None
    code, params = buf[4], buf[5:total - 1]
    ok = checksum(id, length, code, params) == buf[total - 1]
    return total, Frame(id, code, params, ok)
