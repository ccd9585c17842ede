"""A Dynamixel bus of emulated MX-64s: the device side of the wire, as a PtyLink Endpoint.

Bytes from the host are buffered and cut into packets by the shared codecs (dxl2/dxl1);
garbage before a header is dropped and the hunt resumes at the next header. Each packet is
executed by the devices it addresses, and the bus decides who answers, following the
e-manual:

- Broadcast (0xFE) gets statuses only for Ping, Sync Read and Bulk Read (P2), and only for
  Bulk Read (P1: every device would answer a broadcast Ping at once; the SDK refuses it).
  A broadcast Ping is answered by every device, in ID order.
- Status Return Level: 0 answers Ping only, 1 also reads (Read, Sync Read, Bulk Read),
  2 everything. The level in force after the instruction ran decides (a Write that sets
  SRL 0 is not answered), except for Reboot/Factory Reset, whose status goes out first.
- A bad CRC (P2) or checksum (P1) in a packet addressed to one device is answered with CRC
  Error (P2 error 3) / the Checksum bit (P1 0x10) when the SRL would have answered that
  instruction; a corrupted broadcast is dropped silently, since answering it would mean
  every device talking at once. Both manuals define these errors for exactly this case.
- Fast Sync Read (0x8A) and Fast Bulk Read (0x9A) are not MX(2.0) instructions (the
  e-manual lists only X430/540, X330, P and RH-P12-RN(A) firmwares). To an MX-64 they are
  undefined instructions, and undefined instructions sent to 0xFE get no status like every
  broadcast other than Ping/Sync Read/Bulk Read. So the host sees no reply (the SDK reports
  a timeout). Sent to one ID they earn Instruction Error like any unknown instruction.
- Byte-to-byte gap (P2): a partial packet whose next bytes come more than 1.5 ms later is
  dropped and the device waits for a new header. The P1 manual states no such rule.
- A device listens only when its Baud Rate matches the bus (after a baud change or a
  factory reset it drops off, as a real one does). The status of a Write that changes the
  ID goes out under the ID the packet addressed.

Replies are scheduled by `reply_schedule`, a pure function of the bus baud and the sizes
and return delays, so that a later link model can replace it.
"""

from __future__ import annotations

import math

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Callable

from mobets.drivers.protocol import dxl1, dxl2
from mobets.firmware_mock.dynamixel.control_table import baud_matches
from mobets.firmware_mock.dynamixel.device import Mx64
from mobets.firmware_mock.dynamixel.errors import InstructionFault

BITS_PER_BYTE = 10  # start + 8 data + stop
P2_BYTE_GAP_S = 1.5e-3

Output = list[tuple[float, bytes]]


def reply_schedule(baud: int, request_start: float, request_len: int, last_arrival: float,
                   bus_free_at: float, replies: Sequence[tuple[float, int]]) -> list[tuple[float, float]]:
    """(start, end) wire times of each reply, given (return_delay_s, n_bytes) per reply.

    The request's last byte is on the wire request_len byte-times after its first arrived
    (or when it really arrived, if later). The first reply starts one return delay after
    that and after anything still being sent; each next one one return delay after the
    end of the previous one.
    """
    byte_s = BITS_PER_BYTE / baud
    t = max(request_start + request_len * byte_s, last_arrival, bus_free_at)
    times = []
    for delay, n_bytes in replies:
        start = t + delay
        t = start + n_bytes * byte_s
        times.append((start, t))
    return times


@dataclass(frozen=True)
class _Reply:
    device: Mx64
    packet: bytes


_P2_READS = {dxl2.Instruction.READ, dxl2.Instruction.SYNC_READ, dxl2.Instruction.BULK_READ}
_P1_READS = {dxl1.Instruction.READ, dxl1.Instruction.BULK_READ}


class DynamixelBus:
    """`devices` on one wire at `baud`, speaking `protocol` (1 or 2).

    Each reply is sent at the time its last byte would have left the device: the pty hands
    a packet over in one piece, so that is when a host on a real wire would have all of it.

    PtyLink calls `receive` on its own thread; whoever updates the devices from another
    (physics) holds `lock` meanwhile, so that a read never mixes two sensor samples.
    """

    def __init__(self, protocol: int, devices: Sequence[Mx64], baud: int, *,
                 byte_gap_s: float | None = None):
        if protocol not in (1, 2):
            raise ValueError(f"protocol must be 1 or 2, not {protocol}")
        if any(d.protocol != protocol for d in devices):
            raise ValueError(f"every device on a Protocol {protocol}.0 bus needs that firmware")
        self.protocol = protocol
        self.devices = list(devices)
        self.baud = baud
        self.byte_gap_s = byte_gap_s if byte_gap_s is not None else (P2_BYTE_GAP_S if protocol == 2 else None)
        self._codec = dxl2 if protocol == 2 else dxl1
        self._reads = _P2_READS if protocol == 2 else _P1_READS
        self._buf = bytearray()
        self._packet_start = 0.0
        self._last_rx = 0.0
        self._bus_free_at = 0.0
        # Replies are timed at this rate; math.inf turns the wire-time model off (a bench
        # measuring the host's own cost sets that), the devices still need `baud` to hear.
        self.timing_baud: float = baud
        self.lock = threading.RLock()
        self.garbage_bytes = 0  # bytes dropped while hunting for a header
        self.gap_drops = 0  # partial packets dropped by the byte-to-byte gap rule
        # Who hears the bus, and by which ID: asked several times per packet, and it changes
        # only with the device list or a device's registers (ID, Baud Rate).
        self._roster_key: tuple[float, list[tuple[Mx64, bytes]]] | None = None
        self._roster: tuple[list[Mx64], dict[int, list[Mx64]]] = ([], {})
        # Called with a packet's arrival time before a read instruction runs: the devices'
        # sensors sample then (an emulated robot in real time fills their registers here,
        # and only for the packets that read them: a Sync Write needs no fresh sample).
        self.sample: Callable[[float], None] | None = None

    def set_line_baud(self, baud: int) -> None:
        """The host's UART changed rate: the wire runs at it now (the devices at another
        rate stop hearing), and replies take its wire time (unless that model is off)."""
        with self.lock:
            self.baud = baud
            if self.timing_baud != math.inf:
                self.timing_baud = baud

    @property
    def devices_by_id(self) -> dict[int, Mx64]:
        """The devices that hear the bus (Baud Rate matching), by their current ID."""
        return {d.id: d for d in self._listening()}

    # -- Endpoint --------------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> Output:
        with self.lock:
            return self._receive(data, now)[1]

    def receive_packet(self, data: bytes, now: float) -> tuple[int, Output]:
        """As receive, up to the end of the first packet it runs: (bytes of data used, the
        replies). Lock-step feeds a chunk so, to hold what follows a cycle's last setpoint
        until the other bus has its own; a packet only runs once whole, so this is a byte
        at a time's result without a decode per byte."""
        with self.lock:
            return self._receive(data, now, first_packet=True)

    def _receive(self, data: bytes, now: float, first_packet: bool = False) -> tuple[int, Output]:
        if self._buf and self.byte_gap_s is not None and now - self._last_rx > self.byte_gap_s:
            self.gap_drops += 1
            self._buf.clear()
        if not self._buf:
            self._packet_start = now
        self._buf += data
        self._last_rx = now
        out: Output = []
        while self._buf:
            used, frame = self._codec.decode(self._buf)
            if used <= 0:  # dxl2.decode returns < 0 for a lone trailing FF / FF FF: "need more"
                break
            del self._buf[:used]
            start, self._packet_start = self._packet_start, now
            if frame is None:
                self.garbage_bytes += used
                continue
            heard = self._watched_instruction(frame)
            for device in self.devices:
                device.realtime_tick(now)
                if heard:
                    device.heard_instruction(now)
            if self.sample is not None and self._reads_sensors(frame):
                self.sample(now)
            replies = self._execute2(frame) if self.protocol == 2 else self._execute1(frame)
            out += self._schedule(replies, start, used, now)
            if first_packet:
                # what is left is all of data's (what came before could not make a packet)
                rest = len(self._buf)
                self._buf.clear()
                return len(data) - rest, out
        return len(data), out

    def tick(self, now: float) -> Output:
        with self.lock:  # the servos' clocks run on (the Bus Watchdog among them) ...
            for device in self.devices:
                device.realtime_tick(now)
        return []  # ... but a servo speaks only when spoken to

    def _watched_instruction(self, frame) -> bool:
        """Whether the frame restarts the P2 Bus Watchdog: an instruction with a good CRC
        (a corrupted one is no sign of a living host), whoever it addresses."""
        return self.protocol == 2 and not frame.is_status and frame.crc_ok

    def _reads_sensors(self, frame) -> bool:
        if self.protocol == 2:
            return not frame.is_status and frame.instruction in self._reads
        return frame.code in self._reads

    # -- Protocol 2.0 ----------------------------------------------------------------------
    def _execute2(self, f: dxl2.Frame) -> list[_Reply]:
        if f.is_status:
            return []  # another device's status
        I = dxl2.Instruction
        broadcast = f.id == dxl2.BROADCAST_ID
        if not f.crc_ok:
            return self._crc_error(f.id, f.instruction)
        p = f.params
        if f.instruction == I.PING:
            targets = sorted(self._listening(), key=lambda d: d.id) if broadcast else self._addressed(f.id)
            return [self._status(d, None, d.ping_params()) for d in targets]
        if f.instruction in (I.SYNC_READ, I.BULK_READ):
            return self._group_read(_parse_p2_group_read(f.instruction, p)) if broadcast else []
        if f.instruction in (I.SYNC_WRITE, I.BULK_WRITE):
            if broadcast:
                self._group_write(_parse_p2_group_write(f.instruction, p))
            return []
        if f.instruction == I.READ and broadcast:
            return []  # "Read Instructions are not executed when sent to the Broadcast ID"
        if f.instruction == I.FACTORY_RESET and broadcast and p == b"\xff":
            return []  # the MX(2.0) FW42+ guard: broadcast + reset-all is ignored
        return self._each(f.id, f.instruction, broadcast, lambda d: self._run2(d, f.instruction, p))

    def _run2(self, d: Mx64, instruction: int, p: bytes) -> tuple[InstructionFault | None, bytes, Callable | None]:
        I = dxl2.Instruction
        if instruction == I.READ:
            if len(p) != 4:
                return InstructionFault.LENGTH, b"", None
            fault, data = d.read(_u16(p, 0), _u16(p, 2))
            return fault, data, None
        if instruction in (I.WRITE, I.REG_WRITE):
            if len(p) < 3:
                return InstructionFault.LENGTH, b"", None
            op = d.write if instruction == I.WRITE else d.reg_write
            return op(_u16(p, 0), p[2:]), b"", None
        if instruction == I.ACTION:
            return d.action(), b"", None
        if instruction == I.FACTORY_RESET:
            if len(p) != 1:
                return InstructionFault.LENGTH, b"", None
            if p[0] not in (0xFF, 0x01, 0x02):
                return InstructionFault.RANGE, b"", None
            return None, b"", lambda: d.factory_reset(p[0])
        if instruction == I.REBOOT:
            return None, b"", d.reboot
        if instruction == I.CLEAR:
            return d.clear(p), b"", None
        return InstructionFault.INSTRUCTION, b"", None  # incl. Fast Sync/Bulk Read, Control Table Backup

    # -- Protocol 1.0 ----------------------------------------------------------------------
    def _execute1(self, f: dxl1.Frame) -> list[_Reply]:
        I = dxl1.Instruction
        broadcast = f.id == dxl1.BROADCAST_ID
        if not f.checksum_ok:
            return self._crc_error(f.id, f.code)
        p = f.params
        if f.code == I.BULK_READ:
            return self._group_read(_parse_p1_bulk_read(p)) if broadcast else []
        if f.code == I.SYNC_WRITE:
            if broadcast:
                self._group_write(_parse_p1_sync_write(p))
            return []
        if broadcast and f.code in (I.PING, I.READ):
            return []  # every device would answer at once
        return self._each(f.id, f.code, broadcast, lambda d: self._run1(d, f.code, p))

    def _run1(self, d: Mx64, instruction: int, p: bytes) -> tuple[InstructionFault | None, bytes, Callable | None]:
        I = dxl1.Instruction
        if instruction == I.PING:
            return None, b"", None
        if instruction == I.READ:
            if len(p) != 2:
                return InstructionFault.INSTRUCTION, b"", None
            fault, data = d.read(p[0], p[1])
            return fault, data, None
        if instruction in (I.WRITE, I.REG_WRITE):
            if len(p) < 2:
                return InstructionFault.INSTRUCTION, b"", None
            op = d.write if instruction == I.WRITE else d.reg_write
            return op(p[0], p[1:]), b"", None
        if instruction == I.ACTION:
            return d.action(), b"", None
        if instruction == I.FACTORY_RESET:
            return None, b"", d.factory_reset
        return InstructionFault.INSTRUCTION, b"", None  # Reboot (0x08) is a Protocol 2.0 instruction

    # -- shared ----------------------------------------------------------------------------
    def _each(self, packet_id: int, instruction: int, broadcast: bool,
              run: Callable[[Mx64], tuple[InstructionFault | None, bytes, Callable | None]]) -> list[_Reply]:
        """Run a unicast/broadcast instruction on its targets; statuses only for unicast."""
        replies = []
        for d in self._listening() if broadcast else self._addressed(packet_id):
            fault, params, then = run(d)
            if not broadcast and self._answers(d, instruction):
                replies.append(self._status(d, fault, params, packet_id))
            if then is not None:
                then()  # Reboot / Factory Reset: after the status has been sent
        return replies

    def _crc_error(self, packet_id: int, instruction: int) -> list[_Reply]:
        """No device has ID 0xFE, so a corrupted broadcast goes unanswered."""
        return [self._status(d, InstructionFault.CRC, b"", packet_id) for d in self._addressed(packet_id)
                if self._answers(d, instruction)]

    def _group_read(self, requests: list[tuple[int, int, int]]) -> list[_Reply]:
        """(id, address, length) in list order; absent or silent devices are skipped."""
        replies = []
        for dxl_id, address, length in requests:
            for d in self._addressed(dxl_id):
                fault, data = d.read(address, length)
                if d.status_return_level >= 1:
                    replies.append(self._status(d, fault, data))
        return replies

    def _group_write(self, writes: list[tuple[int, int, bytes]]) -> None:
        for dxl_id, address, data in writes:
            for d in self._addressed(dxl_id):
                d.write(address, data)

    def _answers(self, d: Mx64, instruction: int) -> bool:
        if instruction == dxl2.Instruction.PING:  # 0x01 in both protocols
            return True
        return d.status_return_level >= (1 if instruction in self._reads else 2)

    def _status(self, d: Mx64, fault: InstructionFault | None, params: bytes, reply_id: int | None = None) -> _Reply:
        reply_id = d.id if reply_id is None else reply_id
        error = d.status_error(fault)
        packet = dxl2.encode_status(reply_id, error, params) if self.protocol == 2 \
            else dxl1.encode(reply_id, error, params)
        return _Reply(d, packet)

    def _schedule(self, replies: list[_Reply], start: float, length: int, now: float) -> Output:
        times = reply_schedule(self.timing_baud, start, length, now, self._bus_free_at,
                               [(r.device.return_delay_s, len(r.packet)) for r in replies])
        if times:
            self._bus_free_at = times[-1][1]
        return [(end, r.packet) for r, (_, end) in zip(replies, times)]

    def _listening(self) -> list[Mx64]:
        return list(self._current_roster()[0])

    def _addressed(self, dxl_id: int) -> list[Mx64]:
        return list(self._current_roster()[1].get(dxl_id, ()))

    def _current_roster(self) -> tuple[list[Mx64], dict[int, list[Mx64]]]:
        """The listening devices in list order, and those of each ID (several, if IDs clash)."""
        key = (self.baud, [(d, d.bus_identity) for d in self.devices])
        if key != self._roster_key:
            listening = [d for d in self.devices if baud_matches(d.baud_bps, self.baud)]
            by_id: dict[int, list[Mx64]] = {}
            for d in listening:
                by_id.setdefault(d.id, []).append(d)
            self._roster, self._roster_key = (listening, by_id), key
        return self._roster


def _u16(b: bytes, at: int) -> int:
    return b[at] | b[at + 1] << 8


def _first_per_id(entries: list[tuple]) -> list[tuple]:
    """Each ID once, its first entry ("only the first designated parameter is processed")."""
    seen: set[int] = set()
    kept = []
    for entry in entries:
        if entry[0] not in seen:
            seen.add(entry[0])
            kept.append(entry)
    return kept


def _parse_p2_group_read(instruction: int, p: bytes) -> list[tuple[int, int, int]]:
    if instruction == dxl2.Instruction.SYNC_READ:
        if len(p) < 4:
            return []
        return _first_per_id([(i, _u16(p, 0), _u16(p, 2)) for i in p[4:]])
    if len(p) % 5:
        return []
    return _first_per_id([(p[k], _u16(p, k + 1), _u16(p, k + 3)) for k in range(0, len(p), 5)])


def _parse_p2_group_write(instruction: int, p: bytes) -> list[tuple[int, int, bytes]]:
    """Malformed packets write nothing: a device cannot trust any part of them."""
    if instruction == dxl2.Instruction.SYNC_WRITE:
        if len(p) < 4:
            return []
        address, n = _u16(p, 0), _u16(p, 2)
        body = p[4:]
        if n == 0 or len(body) % (n + 1):
            return []
        return [(body[k], address, body[k + 1:k + 1 + n]) for k in range(0, len(body), n + 1)]
    writes, k = [], 0
    while k < len(p):
        if k + 5 > len(p):
            return []
        n = _u16(p, k + 3)
        if n == 0 or k + 5 + n > len(p):
            return []
        writes.append((p[k], _u16(p, k + 1), p[k + 5:k + 5 + n]))
        k += 5 + n
    return _first_per_id(writes)


def _parse_p1_bulk_read(p: bytes) -> list[tuple[int, int, int]]:
    if not p or p[0] != 0x00 or (len(p) - 1) % 3:
        return []
    return _first_per_id([(p[k + 1], p[k + 2], p[k]) for k in range(1, len(p), 3)])


def _parse_p1_sync_write(p: bytes) -> list[tuple[int, int, bytes]]:
    if len(p) < 2 or p[1] == 0 or (len(p) - 2) % (p[1] + 1):
        return []
    address, n, body = p[0], p[1], p[2:]
    return [(body[k], address, body[k + 1:k + 1 + n]) for k in range(0, len(body), n + 1)]
