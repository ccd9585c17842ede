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
"""

from __future__ import annotations

import functools

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from drivers.wheels.frames import RawFrame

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


@functools.lru_cache(maxsize=4096)
def frame_bits(frame: BusFrame) -> int:
    """The frame's length on the wire in bits, intermission included."""
    # Cached: the bit-level CRC and stuffing in Python cost ~40 us a frame, and a cycle's
    # SYNCs, setpoints and status frames repeat their contents more often than not.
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
        self.free_at = float("-inf")
        self.frames_carried = 0
        self.bits_carried = 0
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

    def run(self) -> list[Delivery]:
        """Carry every queued frame, and the answers they provoke, in bus order."""
        out: list[Delivery] = []
        while self._pending:
            if len(out) > _MAX_RUN:
                raise RuntimeError("the simulated bus never went idle: nodes answer each other forever")
            start = max(self.free_at, min(p[0] for p in self._pending))
            winner = min((p for p in self._pending if p[0] <= start), key=lambda p: (p[1], p[2]))
            self._pending.remove(winner)
            _, _, _, frame, source = winner
            bits = frame_bits(frame)
            end = start + bits / self.bitrate
            self.free_at = end
            self.frames_carried += 1
            self.bits_carried += bits
            out.append(Delivery(start, end, frame, source))
            if frame.extended or frame.remote:
                continue  # the boards only understand standard data frames
            for index, node in enumerate(self.nodes):
                if index != source:
                    for when, raw in node.receive((frame.arbitration_id, frame.data), end):
                        self.queue(BusFrame(*raw), when, index)
        return out
