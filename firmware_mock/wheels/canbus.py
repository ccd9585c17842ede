"""A simulated CAN bus: frames take their bit time, and the lowest identifier wins.

A frame occupies the bus for its exact length at the bitrate: the fixed fields, the data,
and the stuff bits its real bit pattern needs (the CRC-15 is computed for that). When the
bus goes idle, the frame with the lowest arbitration key among those ready is sent; every
other node receives it at its last bit and may answer with frames ready a little later.

The simulation is eager: `run` (and `send`, `tick`) carry frames until nothing is pending
and return every delivery with its (future) time, because the caller (an SLCAN adapter
behind a pty) schedules output ahead. Frames queued before one run arbitrate exactly; a
frame queued after a run waits for those already carried, even if its identifier is lower. No error frames, no
bus-off: the emulated nodes never corrupt a frame.

Untimed (`timed = False`, as lock-step runs it), a frame takes no time and a node's answer
is ready as the frame it answers ends: the order and arbitration stay, the bit times go.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from mobets.drivers.wheels.frames import RawFrame

HOST = -1  # the source index of frames from outside the nodes (the adapter's host)
_TAIL_BITS = 13  # CRC delimiter, ACK slot and delimiter, 7 EOF, 3 intermission: never stuffed
_MAX_RUN = 100_000  # frames per run: a reply loop between nodes is a bug, not a workload


class CanNode(Protocol):
    def receive(self, frame: RawFrame, now: float) -> list[tuple[float, RawFrame]]: ...

    def tick(self, now: float) -> list[tuple[float, RawFrame]]: ...


@dataclass(frozen=True)
class BusFrame:
    arbitration_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int | None = None  # a remote frame's DLC; otherwise len(data)

    def __post_init__(self) -> None:
        limit = 0x1FFFFFFF if self.extended else 0x7FF
        if not 0 <= self.arbitration_id <= limit or len(self.data) > 8 or (self.remote and self.data):
            raise ValueError(f"not a classic CAN frame: {self!r}")

    @property
    def length(self) -> int:
        return self.dlc if self.remote and self.dlc is not None else len(self.data)

    @property
    def arbitration_key(self) -> tuple[int, ...]:
        # The bits sent during arbitration, compared in order: a standard frame's dominant
        # IDE beats an extended frame with the same base identifier.
        if not self.extended:
            return (self.arbitration_id, int(self.remote), 0, 0, 0)
        base, ext = self.arbitration_id >> 18, self.arbitration_id & 0x3FFFF
        return (base, 1, 1, ext, int(self.remote))


def crc15(bits: Sequence[int]) -> int:
    """CRC-15/CAN (poly 0x4599, init 0) over a bit sequence, as in the CAN 2.0 spec."""
    crc = 0
    for bit in bits:
        feedback = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def _bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def stuffable_bits(frame: BusFrame) -> list[int]:
    """SOF through CRC: the part of a frame that bit stuffing applies to."""
    if frame.extended:
        head = ([0] + _bits(frame.arbitration_id >> 18, 11) + [1, 1] + _bits(frame.arbitration_id & 0x3FFFF, 18)
                + [int(frame.remote), 0, 0])
    else:
        head = [0] + _bits(frame.arbitration_id, 11) + [int(frame.remote), 0, 0]
    bits = head + _bits(frame.length, 4)
    for byte in frame.data:
        bits += _bits(byte, 8)
    return bits + _bits(crc15(bits), 15)


def stuff_count(bits: Sequence[int]) -> int:
    """Stuff bits a transmitter inserts: one after every five equal bits, counting stuff bits."""
    count, last, run = 0, -1, 0
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            count += 1
            last, run = 1 - bit, 1  # the stuff bit starts the next run
    return count


# frame_bits works on the frame as one integer, a byte at a time: the per-bit reference above
# (stuffable_bits, crc15, stuff_count) costs ~40 us a frame in Python, and every ENCODER and
# DRIVE frame is new (count and cycle byte change), so no cache catches them.
_CRC15_POLY = 0x4599
_INITIAL = 8  # the stuffing state before SOF: no bit sent yet


def _crc15_step(crc: int, bit: int) -> int:
    feedback = bit ^ (crc >> 14)
    crc = (crc << 1) & 0x7FFF
    return crc ^ _CRC15_POLY if feedback else crc


def _crc15_byte_table() -> list[int]:
    """CRC-15 after 8 input bits from a zero register; by linearity the register's own top
    8 bits act as input bits, so one lookup advances any register by a byte."""
    table = []
    for byte in range(256):
        crc = 0
        for i in range(7, -1, -1):
            crc = _crc15_step(crc, (byte >> i) & 1)
        table.append(crc)
    return table


def _stuff_step(state: int, bit: int) -> tuple[int, int]:
    """(stuff bits inserted, next state) after one bit; a state is 4 * last bit + run - 1
    (runs of 1..4 equal bits, as a run of 5 is cut by its stuff bit), or _INITIAL."""
    if state != _INITIAL and state >> 2 == bit:
        run = (state & 3) + 2
        if run == 5:  # the stuff bit (1 - bit) starts a run of its own
            return 1, 4 * (1 - bit)
        return 0, 4 * bit + run - 1
    return 0, 4 * bit


def _stuff_byte_table() -> list[tuple[int, int]]:
    """(stuff bits, next state) for each state and byte, at index state * 256 + byte."""
    table = []
    for state in range(_INITIAL + 1):
        for byte in range(256):
            count, s = 0, state
            for i in range(7, -1, -1):
                n, s = _stuff_step(s, (byte >> i) & 1)
                count += n
            table.append((count, s))
    return table


def _stuff_lead_table() -> list[list[tuple[int, int]]]:
    """(stuff bits, next state) after the first `width` bits (1..7) of a frame, by their
    value: the bits before the first whole byte."""
    table: list[list[tuple[int, int]]] = [[]]
    for width in range(1, 8):
        row = []
        for bits in range(1 << width):
            count, s = 0, _INITIAL
            for i in range(width - 1, -1, -1):
                n, s = _stuff_step(s, (bits >> i) & 1)
                count += n
            row.append((count, s))
        table.append(row)
    return table


_CRC15_TABLE = _crc15_byte_table()
_STUFF_TABLE = _stuff_byte_table()
_STUFF_LEAD = _stuff_lead_table()


def _crc15_int(value: int, width: int) -> int:
    """crc15 of the `width` bits of `value`, most significant first. The bits are taken
    in whole bytes from the top, as if zeros led them: with a zero initial register, a
    zero bit leaves the CRC at zero."""
    crc, table = 0, _CRC15_TABLE
    for shift in range((width - 1) // 8 * 8, -1, -8):
        crc = ((crc << 8) & 0x7FFF) ^ table[((crc >> 7) ^ (value >> shift)) & 0xFF]
    return crc


def _stuff_count_int(value: int, width: int) -> int:
    """stuff_count of the `width` bits of `value`, most significant first."""
    lead, table = width % 8, _STUFF_TABLE
    count, state = _STUFF_LEAD[lead][value >> (width - lead)] if lead else (0, _INITIAL)
    for shift in range(width - lead - 8, -1, -8):
        n, state = table[state * 256 + ((value >> shift) & 0xFF)]
        count += n
    return count


def _head_and_data(frame: BusFrame) -> tuple[int, int]:
    """SOF through the data field as (value, width): the bits the CRC covers."""
    remote = int(frame.remote)
    if frame.extended:
        base, ext = frame.arbitration_id >> 18, frame.arbitration_id & 0x3FFFF
        value, width = (((base << 2 | 0b11) << 18 | ext) << 3) | remote << 2, 35  # SRR, IDE; RTR, r1, r0
    else:
        value, width = (frame.arbitration_id << 3) | remote << 2, 15  # RTR, IDE, r0
    value, width = value << 4 | frame.length, width + 4
    n = len(frame.data)
    return value << 8 * n | int.from_bytes(frame.data, "big"), width + 8 * n


@functools.lru_cache(maxsize=4096)
def frame_bits(frame: BusFrame) -> int:
    """The frame's length on the wire in bits, intermission included; the same count as
    stuffable_bits and stuff_count give, computed a byte at a time."""
    # Cached as well: a cycle's SYNCs, setpoints and status frames repeat their contents.
    value, width = _head_and_data(frame)
    stuffable = value << 15 | _crc15_int(value, width)
    return width + 15 + _stuff_count_int(stuffable, width + 15) + _TAIL_BITS


def reference_frame_bits(frame: BusFrame) -> int:
    """frame_bits bit by bit, as the CAN specification states it (for tests)."""
    bits = stuffable_bits(frame)
    return len(bits) + stuff_count(bits) + _TAIL_BITS


@dataclass(frozen=True)
class Delivery:
    start: float
    end: float  # the last bit: receivers act now
    frame: BusFrame
    source: int  # index of the sending node, or HOST


class SimulatedBus:
    def __init__(self, nodes: Sequence[CanNode], bitrate: float):
        if bitrate <= 0:
            raise ValueError("bitrate must be > 0")
        self.nodes = list(nodes)
        self.bitrate = float(bitrate)
        self.timed = True  # False: frames take no time, answers are ready at once (lock-step)
        self.free_at = float("-inf")
        self.frames_carried = 0
        self._pending: list[tuple[float, tuple[int, ...], int, BusFrame, int]] = []
        self._seq = 0

    def queue(self, frame: BusFrame, ready: float, source: int = HOST) -> None:
        """A frame that contends for the bus from `ready` on, at the next run()."""
        self._pending.append((ready, frame.arbitration_key, self._seq, frame, source))
        self._seq += 1

    def send(self, frame: BusFrame, ready: float, source: int = HOST) -> list[Delivery]:
        self.queue(frame, ready, source)
        return self.run()

    def tick(self, now: float) -> list[Delivery]:
        """Let every node act on the passing of time, and run the bus dry."""
        for index, node in enumerate(self.nodes):
            for when, raw in node.tick(now):
                self.queue(BusFrame(*raw), when, index)
        return self.run()

    def _arbitrate(self) -> tuple[float, tuple[float, tuple[int, ...], int, BusFrame, int]]:
        """When the bus next starts a frame, and the pending frame that wins it: the lowest
        arbitration key (then the first queued) among those ready by then."""
        pending = self._pending
        start = max(self.free_at, min(pending)[0])  # the sequence number settles ties: frames never compare
        return start, min([(p[1], p[2], p) for p in pending if p[0] <= start])[2]

    def run(self) -> list[Delivery]:
        """Carry every queued frame, and the answers they provoke, in bus order."""
        out: list[Delivery] = []
        while self._pending:
            if len(out) > _MAX_RUN:
                raise RuntimeError("the simulated bus never went idle: nodes answer each other forever")
            start, winner = self._arbitrate()
            self._pending.remove(winner)
            _, _, _, frame, source = winner
            # untimed, a frame's length (its CRC and stuffing worked out) is of no use
            end = start + frame_bits(frame) / self.bitrate if self.timed else start
            self.free_at = end
            self.frames_carried += 1
            out.append(Delivery(start, end, frame, source))
            if frame.extended or frame.remote:
                continue  # the boards only understand standard data frames
            for index, node in enumerate(self.nodes):
                if index != source:
                    for when, raw in node.receive((frame.arbitration_id, frame.data), end):
                        self.queue(BusFrame(*raw), when if self.timed else end, index)
        return out
