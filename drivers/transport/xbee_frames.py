"""XBee API frames on a byte stream: cutting the stream into frames, and building them.

digi-xbee's packet classes build, check and parse one frame (docs/protocol-facts.md §6);
what they do not do is find frames in a stream. `ApiFrameReader` does that part only:
find 0x7E, undo AP=2 escaping, take LENGTH + 4 bytes, and hand the frame to
`digi.xbee.packets.factory.build_frame`, which checks the checksum. Escaping must be undone
first: build_frame reads the frame type at byte 3 before it would unescape.

In AP=1 a 0x7E inside the data looks like a frame start; a frame whose checksum fails is
dropped one byte at a time until the next real start, so bad bytes delay frames behind
them but never swallow them. In AP=2 a raw 0x7E is always a start, which is why AP=2 exists.
"""

from __future__ import annotations

from collections.abc import Iterator

from digi.xbee.exception import InvalidPacketException
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets.base import XBeeAPIPacket
from digi.xbee.packets.common import TransmitPacket
from digi.xbee.packets.factory import build_frame

START = 0x7E
ESCAPE = 0x7D
MAX_FRAME_DATA = 0x200  # a longer LENGTH field is noise: no Zigbee frame is that long


def chunks(payload: bytes, size: int) -> Iterator[bytes]:
    for i in range(0, len(payload), size):
        yield payload[i : i + size]


def transmit_frame(frame_id: int, dest: XBee64BitAddress, data: bytes, escaped: bool, tx_options: int = 0) -> bytes:
    """One 0x10 Transmit Request to dest (16-bit address unknown: FFFE)."""
    packet = TransmitPacket(frame_id, dest, XBee16BitAddress.UNKNOWN_ADDRESS, 0, tx_options, bytearray(data))
    return bytes(packet.output(escaped=escaped))


class ApiFrameReader:
    def __init__(self, escaped: bool):
        self.escaped = escaped
        self.bad_frames = 0
        self._buf = bytearray()

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[XBeeAPIPacket]:
        self._buf += data
        packets = []
        while True:
            start = self._buf.find(START)
            if start < 0:
                self._buf.clear()
                return packets
            del self._buf[:start]
            frame, used = self._cut()
            if used == 0:
                return packets  # incomplete: wait for more bytes
            if frame is None:
                self.bad_frames += 1
                del self._buf[:used]
                continue
            try:
                packets.append(build_frame(bytearray(frame), OperatingMode.API_MODE))
            except InvalidPacketException:
                self.bad_frames += 1
                del self._buf[:1]  # resynchronise on the next 0x7E
                continue
            del self._buf[:used]

    def _cut(self) -> tuple[bytes | None, int]:
        """(unescaped frame, raw bytes it used); (None, 0) = need more; (None, k) = drop k."""
        if not self.escaped:
            if len(self._buf) < 3:
                return None, 0
            length = self._buf[1] << 8 | self._buf[2]
            if not 0 < length <= MAX_FRAME_DATA:
                return None, 1
            total = length + 4
            return (bytes(self._buf[:total]), total) if len(self._buf) >= total else (None, 0)
        out = bytearray([START])
        escape = False
        for i in range(1, len(self._buf)):
            b = self._buf[i]
            if b == START:
                return None, i  # a new frame starts inside this one: this one was cut short
            if b == ESCAPE:
                escape = True
                continue
            out.append(b ^ 0x20 if escape else b)
            escape = False
            if len(out) >= 3:
                length = out[1] << 8 | out[2]
                if not 0 < length <= MAX_FRAME_DATA:
                    return None, i + 1
                if len(out) == length + 4:
                    return bytes(out), i + 1
        return None, 0
