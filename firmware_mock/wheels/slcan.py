"""An emulated SLCAN (Lawicel ASCII) USB-CAN adapter with wheel boards behind it.

It is an Endpoint for firmware_mock.pty_link.PtyLink: python-can's `slcan` interface opens
the pty and talks to it as to a CANable or CANUSB. The command set is what python-can 4.6
(`can/interfaces/slcan.py`) sends and parses, plus the usual Lawicel queries; see the table
in docs/wheel-protocol.md. Every command ends in CR; the answer is CR (OK) or BEL (error).

Frames the host sends go onto a SimulatedBus with the boards; what the boards send comes
back as `tIIILDD..\r` lines, stamped with the time their last bit left the bus (plus the
adapter's USB latency), so replies arrive when a real bus would have carried them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from mobets.firmware_mock.wheels.canbus import (
    HOST,
    BusFrame,
    CanNode,
    Delivery,
    SimulatedBus,
)

Output = list[tuple[float, bytes]]

OK = b"\r"
ERROR = b"\a"
BITRATES = {"0": 10_000, "1": 20_000, "2": 50_000, "3": 100_000, "4": 125_000, "5": 250_000,
            "6": 500_000, "7": 750_000, "8": 1_000_000, "9": 83_300}
_MAX_LINE = 64  # longer than any command: a runaway line is garbage, not a frame
_ACCEPTED = set("MmXQW")  # filters, auto-poll, auto-start: accepted, not modelled
_SJA1000_CLOCK = 8_000_000
_HEX = frozenset("0123456789abcdefABCDEF")


def btr_bitrate(btr0: int, btr1: int) -> float:
    """The bitrate these SJA1000 timing registers give at python-can's 8 MHz CAN clock."""
    prescaler = (btr0 & 0x3F) + 1
    quanta = 1 + ((btr1 & 0x0F) + 1) + (((btr1 >> 4) & 0x07) + 1)
    return _SJA1000_CLOCK / (prescaler * quanta)


class SlcanAdapter:
    def __init__(self, nodes: Sequence[CanNode], bitrate: int = 1_000_000, usb_latency_s: float = 0.0,
                 version: str = "1013", serial_number: str = "MB01"):
        self.bus = SimulatedBus(nodes, bitrate)
        self.usb_latency_s = usb_latency_s
        self.version = version
        self.serial_number = serial_number
        self.is_open = False
        self.listen_only = False
        self.timestamps = False
        # The latest command lines, for tests and debugging; bounded, as a HIL run is long.
        self.commands: deque[str] = deque(maxlen=1000)
        self.frames_to_host = 0
        self._buffer = bytearray()

    @property
    def bitrate(self) -> float:
        return self.bus.bitrate

    # --- Endpoint ------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> Output:
        # Frames of one chunk are queued first and carried in one run, so that they
        # arbitrate against each other as frames queued together in a real adapter do.
        out: Output = []
        self._buffer += data
        while True:
            end = self._buffer.find(b"\r")
            if end < 0:
                if len(self._buffer) > _MAX_LINE:
                    self._buffer.clear()
                    out.append((now + self.usb_latency_s, ERROR))
                break
            raw = bytes(self._buffer[:end]).lstrip(b"\n")
            del self._buffer[: end + 1]
            out += self._command(raw, now)
        return out + self._to_host(self.bus.run())

    def receive_packet(self, data: bytes, now: float) -> tuple[int, Output]:
        """As receive, up to the end of the first command (its "\\r") or the byte that makes
        the line a runaway: (bytes of data used, the replies). Lock-step feeds a chunk so,
        with the result of a byte at a time."""
        end = data.find(b"\r")
        used = min(len(data) if end < 0 else end + 1, _MAX_LINE + 1 - len(self._buffer))
        return used, self.receive(data[:used], now)

    def tick(self, now: float) -> Output:
        return self._to_host(self.bus.tick(now))

    # --- commands ------------------------------------------------------------------------

    def _command(self, raw: bytes, now: float) -> Output:
        at = now + self.usb_latency_s
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            return [(at, ERROR)]
        self.commands.append(line)
        if not line:
            return [(at, OK)]  # python-can sends an empty command for "no FD data bitrate"
        op, arg = line[0], line[1:]
        if op in "tTrR":
            return self._transmit(op, arg, at)
        if op == "O" or op == "L":
            if self.is_open or arg:
                return [(at, ERROR)]
            self.is_open, self.listen_only = True, op == "L"
            return [(at, OK)]
        if op == "C":
            self.is_open = False  # OK even when closed: python-can closes before setting a bitrate
            return [(at, OK)]
        if op in "Ss":
            return [(at, self._set_bitrate(op, arg))]
        if op == "Z" and arg in ("0", "1"):
            self.timestamps = arg == "1"
            return [(at, OK)]
        if op == "V" and not arg:
            return [(at, f"V{self.version}\r".encode())]
        if op == "N" and not arg:
            return [(at, f"N{self.serial_number}\r".encode())]
        if op == "F" and not arg:
            return [(at, b"F00\r")]  # no FIFO overrun, no bus errors: the emulated bus is clean
        if op in _ACCEPTED:
            return [(at, OK)]
        return [(at, ERROR)]

    def _set_bitrate(self, op: str, arg: str) -> bytes:
        if self.is_open:
            return ERROR
        if op == "S":
            if arg not in BITRATES:
                return ERROR
            self.bus.bitrate = float(BITRATES[arg])
            return OK
        if len(arg) != 4 or not _HEX.issuperset(arg):
            return ERROR
        self.bus.bitrate = btr_bitrate(int(arg[:2], 16), int(arg[2:], 16))
        return OK

    def _transmit(self, op: str, arg: str, at: float) -> Output:
        if not self.is_open or self.listen_only:
            return [(at, ERROR)]
        extended, remote = op in "TR", op in "rR"
        id_len = 8 if extended else 3
        # Strictly hex: int() would also take '+', '_' and spaces, which no adapter does.
        if len(arg) < id_len + 1 or not _HEX.issuperset(arg):
            return [(at, ERROR)]
        arbitration_id, dlc, payload = int(arg[:id_len], 16), int(arg[id_len], 16), arg[id_len + 1:]
        if dlc > 8 or len(payload) != (0 if remote else 2 * dlc):
            return [(at, ERROR)]
        try:
            frame = BusFrame(arbitration_id, bytes.fromhex(payload), extended, remote, dlc if remote else None)
        except ValueError:  # an identifier beyond 11 (or 29) bits
            return [(at, ERROR)]
        self.bus.queue(frame, at, HOST)
        return [(at, b"Z\r" if extended else b"z\r")]

    # --- frames to the host ----------------------------------------------------------------

    def _to_host(self, deliveries: list[Delivery]) -> Output:
        if not self.is_open:
            return []
        out: Output = []
        for d in deliveries:
            if d.source == HOST:
                continue  # an adapter does not echo its own transmissions
            out.append((d.end + self.usb_latency_s, self._line(d)))
            self.frames_to_host += 1
        return out

    def _line(self, d: Delivery) -> bytes:
        fr = d.frame
        kind = ("R" if fr.remote else "T") if fr.extended else ("r" if fr.remote else "t")
        ident = f"{fr.arbitration_id:08X}" if fr.extended else f"{fr.arbitration_id:03X}"
        text = f"{kind}{ident}{fr.length:d}{fr.data.hex().upper()}"
        if self.timestamps:
            text += f"{int(d.end * 1000) % 60000:04X}"
        return (text + "\r").encode("ascii")
