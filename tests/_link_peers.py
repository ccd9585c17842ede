"""Device-side peers for link tests: tiny PtyLink endpoints the test scripts.

They parse what the host sends with the reference codecs (drivers.protocol) and, for the
radio, with digi-xbee's packet classes on whole frames cut by a splitter of their own, so
a bug in the host-side stream reader is not shared by the peer that checks it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.status import TransmitStatus
from digi.xbee.packets.base import XBeePacket
from digi.xbee.packets.common import ReceivePacket, TransmitPacket, TransmitStatusPacket
from digi.xbee.packets.factory import build_frame
from dynamixel_sdk import PortHandler
from mobets.drivers.dynamixel import PacketTiming, TransportPortHandler
from mobets.drivers.protocol import dxl1, dxl2
from mobets.firmware_mock.pty_link import PtyLink

REMOTE = "0013A20012345678"
OTHER = "0013A200DEADBEEF"


class DxlDevice:
    """Answers each whole instruction packet with reply(frame) -> bytes, after `delay` s."""

    def __init__(self, reply: Callable[[object], bytes | None], protocol: float = 2.0, delay: float = 0.0,
                 byte_gap: float | None = None):
        self.reply = reply
        self.byte_gap = byte_gap  # send replies one byte at a time, this far apart
        self.decode = dxl2.decode if protocol == 2.0 else dxl1.decode
        self.delay = delay
        self.received = bytearray()  # everything, as it came
        self.packets: list[bytes] = []  # one entry per framed packet
        self._buf = bytearray()

    def receive(self, data: bytes, now: float):
        self.received += data
        self._buf += data
        out = []
        while self._buf:
            used, frame = self.decode(self._buf)
            if used == 0:
                break
            raw = bytes(self._buf[:used])
            del self._buf[:used]
            if frame is None:
                continue
            self.packets.append(raw)
            answer = self.reply(frame)
            if answer and self.byte_gap is None:
                out.append((now + self.delay, answer))
            elif answer:
                out += [(now + self.delay + i * self.byte_gap, answer[i : i + 1]) for i in range(len(answer))]
        return out

    def tick(self, now: float):
        return []


def _split_frames(buf: bytearray, escaped: bool) -> list[bytearray]:
    """Whole, unescaped frames from the front of buf (consumed); a partial tail stays."""
    frames = []
    while True:
        start = buf.find(0x7E)
        if start < 0:
            buf.clear()
            return frames
        del buf[:start]
        nxt = buf.find(0x7E, 1) if escaped else -1
        seg = buf[1:] if nxt < 0 else buf[1:nxt]
        body = XBeePacket.unescape_data(seg) if escaped else seg
        if len(body) < 2 or len(body) < (body[0] << 8 | body[1]) + 3:
            return frames
        n = (body[0] << 8 | body[1]) + 3
        frames.append(bytearray([0x7E]) + body[:n])
        if escaped:
            # consume raw bytes up to the escaped length of this frame
            raw_len, k = 1, 0
            while k < n:
                raw_len += 2 if buf[raw_len] == 0x7D else 1
                k += 1
            del buf[:raw_len]
        else:
            del buf[: n + 1]


class XBeeRadio:
    """The host's XBee in API mode, with `device` (bytes -> bytes) behind the remote radio."""

    def __init__(self, device: Callable[[bytes], bytes | None] | None = None, escaped: bool = False,
                 remote: str = REMOTE, max_payload: int = 84):
        self.device = device
        self.escaped = escaped
        self.remote = XBee64BitAddress.from_hex_string(remote)
        self.max_payload = max_payload
        self.delivery = TransmitStatus.SUCCESS  # what the next 0x8B reports
        self.received = bytearray()  # raw bytes from the host
        self.requests: list[TransmitPacket] = []
        self._buf = bytearray()

    def frame(self, packet) -> bytes:
        return bytes(packet.output(escaped=self.escaped))

    def rx_packet(self, data: bytes, source: XBee64BitAddress | None = None) -> bytes:
        return self.frame(ReceivePacket(source or self.remote, XBee16BitAddress.from_hex_string("1234"), 0x01,
                                        bytearray(data)))

    def receive(self, data: bytes, now: float):
        self.received += data
        self._buf += data
        out = []
        for raw in _split_frames(self._buf, self.escaped):
            packet = build_frame(raw, OperatingMode.API_MODE)
            if not isinstance(packet, TransmitPacket):
                continue
            self.requests.append(packet)
            status = TransmitStatusPacket(packet.frame_id, XBee16BitAddress.from_hex_string("1234"), 0, self.delivery)
            out.append((now, self.frame(status)))
            if self.delivery is TransmitStatus.SUCCESS and self.device is not None:
                answer = self.device(bytes(packet.rf_data or b""))
                for i in range(0, len(answer or b""), self.max_payload):
                    out.append((now, self.rx_packet(answer[i : i + self.max_payload])))
        return out

    def tick(self, now: float):
        return []


class SlcanAdapter:
    """An slcan (LAWICEL) adapter: OK (CR) to every command; records the lines."""

    def __init__(self):
        self.lines: list[bytes] = []
        self._buf = bytearray()

    def __call__(self, data: bytes) -> bytes:
        self._buf += data
        reply = b""
        while b"\r" in self._buf:
            line, _, rest = bytes(self._buf).partition(b"\r")
            self._buf = bytearray(rest)
            self.lines.append(line)
            reply += b"\r"
        return reply


class Servo:
    """A P2 servo behind the pty: a small register file, and a switch to go silent."""

    def __init__(self, registers: dict[int, int] | None = None):
        self.mem = bytearray(256)
        for addr, value in (registers or {}).items():
            self.mem[addr : addr + 4] = value.to_bytes(4, "little")
        self.silent = False
        self.corrupt_next = False

    def __call__(self, frame) -> bytes | None:
        if self.silent:
            return None
        p = frame.params
        if frame.instruction == dxl2.Instruction.READ:
            addr, n = p[0] | p[1] << 8, p[2] | p[3] << 8
            out = bytearray(dxl2.encode_status(frame.id, 0, bytes(self.mem[addr : addr + n])))
        elif frame.instruction == dxl2.Instruction.WRITE:
            addr = p[0] | p[1] << 8
            self.mem[addr : addr + len(p) - 2] = p[2:]
            out = bytearray(dxl2.encode_status(frame.id, 0))
        elif frame.instruction == dxl2.Instruction.SYNC_READ:
            addr, n = p[0] | p[1] << 8, p[2] | p[3] << 8
            out = bytearray(b"".join(dxl2.encode_status(i, 0, bytes(self.mem[addr : addr + n])) for i in p[4:]))
        else:
            return None
        if self.corrupt_next:
            self.corrupt_next = False
            out[-1] ^= 0xFF
        return bytes(out)


@contextmanager
def serving(reply, protocol: float = 2.0, delay: float = 0.0,
            byte_gap: float | None = None) -> Iterator[tuple[DxlDevice, str]]:
    device = DxlDevice(reply, protocol, delay, byte_gap)
    with PtyLink(device) as link:
        yield device, link.path


class PortFactory:
    """Both kinds of port on a pty path; close_all() at teardown."""

    def __init__(self, timing: PacketTiming):
        self.timing = timing
        self.made: list = []

    def ours(self, path: str, protocol: float = 2.0, query: str = "", baud: int = 1_000_000) -> TransportPortHandler:
        port = TransportPortHandler.from_url(f"pty://{path}{query}", baud, protocol, self.timing)
        assert port.openPort()
        self.made.append(port)
        return port

    def plain(self, path: str) -> PortHandler:
        port = PortHandler(path)
        assert port.openPort()
        self.made.append(port)
        return port

    def close_all(self) -> None:
        for port in self.made:
            port.closePort()
