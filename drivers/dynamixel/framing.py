"""Byte-level repairs between dynamixel-sdk 4.1.0 and the wire (docs/protocol-facts.md §4).

TX: `txPacket` throws away `addStuffing`'s result, so a packet whose INST..PARAMS hold
FF FF FD goes out unstuffed with the wrong LENGTH and CRC. `restuff` re-frames it.

RX: `rxPacket` runs `removeStuffing`, which compacts in place and then tests bytes it has
already overwritten: data FF FF FD FF FD FD comes out wrong. It also mistakes genuine data
FF FF FD FD for stuffing, and may take the CRC's first byte as the FD after a trailing
FF FF FD. So the port does not hand the SDK what came off the wire: it frames each status
packet itself (drivers.protocol.dxl2), and hands over a packet `X`, with LENGTH and CRC
recomputed, chosen so that the SDK's own removeStuffing(X) gives exactly the true
(unstuffed) body. Usually X is the unstuffed body itself (nothing to remove); when that
would be misread, the stuffed body or, rarely, a searched one. Every candidate is checked
by running the SDK's removeStuffing, so a hand-over is right by construction.
"""

from __future__ import annotations

from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler
from mobets.drivers.dynamixel.counters import PortCounters
from mobets.drivers.protocol import dxl1, dxl2

FF, FD = 0xFF, 0xFD
_MARK = b"\xff\xff\xfd"
_PREFIX = 7  # FF FF FD 00 ID LEN_L LEN_H
_SDK = Protocol2PacketHandler()
SEARCH_BUDGET = 20_000  # nodes; pathological bodies fall back to passing the frame as is


def _packet(id: int, body: bytes) -> bytes:
    length = len(body) + 2
    head = dxl2.HEADER + bytes([id, length & 0xFF, length >> 8]) + body
    crc = dxl2.crc16(head)
    return head + bytes([crc & 0xFF, crc >> 8])


# --- TX ------------------------------------------------------------------------------------


def restuff(packet: bytes) -> bytes:
    """The Protocol 2.0 packet as it should have been sent (itself when no stuffing is due)."""
    if len(packet) < _PREFIX + 3 or packet[:4] != dxl2.HEADER:
        return packet
    length = packet[5] | packet[6] << 8
    end = _PREFIX + length
    body = packet[_PREFIX : end - 2]
    if _MARK not in body or end > len(packet):
        return packet
    return dxl2.encode(packet[4], body[0], body[1:]) + packet[end:]


def replies_expected(protocol: float, packet: bytes) -> int:
    """How many status packets an instruction packet asks for (each adds a return delay)."""
    if protocol == 2.0:
        _, frame = dxl2.decode(packet)
        if frame is None:
            return 1
        n = len(frame.params)
        if frame.instruction in (dxl2.Instruction.SYNC_READ, dxl2.Instruction.FAST_SYNC_READ):
            return max(1, n - 4)
        if frame.instruction in (dxl2.Instruction.BULK_READ, dxl2.Instruction.FAST_BULK_READ):
            return max(1, n // 5)
        return 1
    _, frame = dxl1.decode(packet)
    if frame is not None and frame.code == dxl1.Instruction.BULK_READ:
        return max(1, (len(frame.params) - 1) // 3)
    return 1


# --- RX ------------------------------------------------------------------------------------


def _sdk_reads(id: int, x: bytes) -> bytes:
    """What the SDK's removeStuffing makes of a packet with body x."""
    out = _SDK.removeStuffing(list(_packet(id, x)))
    return bytes(out[_PREFIX : _PREFIX + (out[5] | out[6] << 8) - 2])


def sdk_preimage(id: int, body: bytes, budget: int = SEARCH_BUDGET) -> bytes | None:
    """A body X with removeStuffing(packet(X)) == packet(body), or None within budget."""
    for x in (body, dxl2.stuff(body)):
        if _sdk_reads(id, x) == body:
            return x
    # X is body with FDs inserted. Search depth-first, simulating removeStuffing's pass:
    # it reads X[j], X[j+1] as received and p[j-1], p[j-2] as already compacted (out).
    n, nodes = len(body), [0]

    def current(x: list[int], out: list[int], k: int) -> int:
        return -1 if k < 0 else (out[k] if k < len(out) else x[k])

    def search(x: list[int], out: list[int]) -> bytes | None:
        nodes[0] += 1
        if nodes[0] > budget or len(x) - n > 16:
            return None
        if len(x) >= n and len(out) >= n - 1 and _sdk_reads(id, bytes(x)) == body:
            return bytes(x)
        for b in dict.fromkeys([*body[len(out) : len(out) + 2], FD]):
            x.append(b)
            j, nxt = len(x) - 2, out
            if j >= 0:
                skip = x[j] == FD and x[j + 1] == FD and current(x, out, j - 1) == FF and current(x, out, j - 2) == FF
                if not skip:
                    nxt = out + [x[j]]
            if len(nxt) <= n and nxt == list(body[: len(nxt)]):
                found = search(x, nxt)
                if found is not None:
                    return found
            x.pop()
        return None

    return search([], [])


class Dxl2RxFramer:
    """Bytes off the wire in; bytes for the SDK out, one whole packet at a time."""

    def __init__(self, counters: PortCounters):
        self.counters = counters
        self._raw = bytearray()
        self._out = bytearray()

    @property
    def pending(self) -> int:
        return len(self._out) + len(self._raw)

    def reset(self) -> None:
        self._raw.clear()
        self._out.clear()

    def feed(self, data: bytes) -> None:
        self._raw += data
        while self._raw:
            used, frame = dxl2.decode(self._raw)
            if used <= 0:  # need more (dxl2.decode can return < 0 for a short FF.. tail)
                return
            chunk = bytes(self._raw[:used])
            del self._raw[:used]
            if frame is not None and not frame.crc_ok:
                self.counters.crc_errors += 1
            elif frame is not None and frame.is_status and chunk[4] != dxl2.BROADCAST_ID:
                chunk = self._for_sdk(frame, chunk)
            # Garbage, bad CRCs and fast-read packets (ID FE, never stuffed) pass as they
            # came, so the SDK reports them the way it always has.
            self._out += chunk

    def _for_sdk(self, frame: dxl2.Frame, raw: bytes) -> bytes:
        if _MARK not in raw[_PREFIX:-2]:
            return raw  # no FF FF FD in the body: removeStuffing leaves it alone
        body = bytes([dxl2.STATUS, frame.error]) + frame.params
        x = sdk_preimage(frame.id, body)
        if x is None:
            self.counters.rx_unfixable += 1
            return raw
        self.counters.rx_reframed += 1
        return _packet(frame.id, x)

    def take(self, n: int) -> bytes:
        out = bytes(self._out[:n])
        del self._out[:n]
        return out

    def flush(self, n: int) -> bytes:
        """At the deadline: hand over a partial packet too (the SDK then says CORRUPT, not TIMEOUT)."""
        self._out += self._raw
        self._raw.clear()
        return self.take(n)


class Dxl1RxFramer(Dxl2RxFramer):
    """Protocol 1.0 has no stuffing: bytes pass at once; checksums are counted on a copy."""

    def feed(self, data: bytes) -> None:
        self._out += data
        self._raw += data
        while self._raw:
            used, frame = dxl1.decode(self._raw)
            if used <= 0:
                return
            del self._raw[:used]
            if frame is not None and not frame.checksum_ok:
                self.counters.crc_errors += 1

    @property
    def pending(self) -> int:
        return len(self._out)

    def flush(self, n: int) -> bytes:
        self._raw.clear()
        return self.take(n)
