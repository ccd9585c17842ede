"""TransportPortHandler: dynamixel-sdk's PortHandler on any Transport, with its bugs fixed.

The packet handlers touch a port only through is_using, clearPort, writePort, readPort,
setPacketTimeout(Millis), isPacketTimeout and getBaudRate (docs/protocol-facts.md §4), so
those are what this class redefines:

- the clock is time.monotonic(), so an NTP step neither fires nor stalls a timeout;
- the timeout comes from the link (drivers.dynamixel.timing), not a fixed 34 ms;
- readPort blocks in select() until bytes arrive or the packet deadline passes. The SDK's
  rxPacket loops `readPort(); isPacketTimeout()`; with timeout=0 that loop spins a core
  for the whole wait, here it sleeps in the kernel;
- writePort re-stuffs Protocol 2.0 packets the SDK sent unstuffed, and readPort re-frames
  stuffed status packets so the SDK's removeStuffing reads them right (framing.py);
- any baud is allowed on a link that is not a real UART (a pty, 4.5 Mbps included).
"""

from __future__ import annotations

import time

from dynamixel_sdk import PortHandler
from mobets.drivers.dynamixel.counters import PortCounters
from mobets.drivers.dynamixel.framing import (
    Dxl1RxFramer,
    Dxl2RxFramer,
    replies_expected,
    restuff,
)
from mobets.drivers.dynamixel.timing import PacketTiming
from mobets.drivers.transport import Transport, TransportError, make_transport

# The SDK's list, plus the Dynamixel rates it leaves out: P2 code 7 (4.5M), and the P1
# MX values 2M/(v+1) for v = 9, 7, 4 and 250 (200k, 250k, 400k, 2.25M).
SDK_BAUDS = frozenset({9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
                       1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000})
DYNAMIXEL_BAUDS = frozenset({200000, 250000, 400000, 2250000, 4500000})
RX_CHUNK = 4096
# The quiet that ends an abandoned transaction: a status of this size would be under way.
MAX_STATUS_BYTES = 64


class TransportPortHandler(PortHandler):
    def __init__(self, transport: Transport, protocol_version: float = 2.0, timing: PacketTiming | None = None):
        if protocol_version not in (1.0, 2.0):
            raise ValueError(f"protocol_version must be 1.0 or 2.0, got {protocol_version}")
        super().__init__(transport.url)
        self.transport = transport
        self.protocol_version = float(protocol_version)
        self.timing = timing or PacketTiming()
        self.baudrate = transport.baud
        self.counters = PortCounters()
        framer = Dxl2RxFramer if self.protocol_version == 2.0 else Dxl1RxFramer
        self._framer = framer(self.counters)
        self._deadline = float("-inf")  # monotonic s; in the past = no reply awaited
        self._fired = True
        self._tx_bytes = 0
        self._replies = 1

    @classmethod
    def from_url(cls, url: str, baud: int = 1_000_000, protocol_version: float = 2.0,
                 timing: PacketTiming | None = None) -> TransportPortHandler:
        """A port on the transport named by url; openPort() opens it."""
        return cls(make_transport(url, baud), protocol_version, timing)

    # --- open / close ----------------------------------------------------------------------

    def setupPort(self, cflag_baud: int) -> bool:
        if not self.transport.is_open:
            self.transport.open()
        if self.transport.baud != self.baudrate:
            self.transport.baud = self.baudrate
        self.tx_time_per_byte = 10_000.0 / self.baudrate  # ms, kept for the SDK's broadcastPing
        self.is_open = True
        self.clearPort()
        return True

    def closePort(self) -> None:
        self.transport.close()
        self.is_open = False

    def clearPort(self) -> None:
        self.transport.reset_input_buffer()
        self._framer.reset()

    def abandon_transaction(self, max_wait_s: float = 0.5) -> int:
        """End a transaction that an interrupt cut short, so that the next one is heard.

        A KeyboardInterrupt between the SDK's txPacket and rxPacket leaves is_using set
        (every later call, the torque off included, returns COMM_PORT_BUSY) and the reply
        still on its way (it would pass for the answer to the next instruction). So: the
        flag down, then the line read and dropped until it has been quiet for one status's
        timeout, at most max_wait_s. Returns the bytes dropped.

        With no transaction open, the last one answered in time and nothing on the line
        (a run that ended on its own), it returns at once: the quiet wait would hold every
        torque off back by a status's timeout (50 ms on the robot, a quarter second in
        lock-step). After a status that timed out (the SDK frees the port then), the
        status may still be on its way, and is waited for."""
        if not (self.is_using or self._fired or self._framer.pending or self.transport.in_waiting):
            return 0
        self.is_using = False
        dropped = self._framer.pending
        self._framer.reset()
        quiet_s = self.timing.timeout_s(self.baudrate, self.transport.latency_s, 0, MAX_STATUS_BYTES)
        give_up = time.monotonic() + max_wait_s
        while time.monotonic() < give_up:
            chunk = self.transport.read(RX_CHUNK, min(quiet_s, max(0.0, give_up - time.monotonic())))
            if not chunk:
                break
            dropped += len(chunk)
        self.transport.reset_input_buffer()
        return dropped

    def getBytesAvailable(self) -> int:
        return self._framer.pending + self.transport.in_waiting

    def getCFlagBaud(self, baudrate: int) -> int:
        if baudrate in SDK_BAUDS or baudrate in DYNAMIXEL_BAUDS:
            return baudrate
        return baudrate if (not self.transport.real_uart and baudrate > 0) else -1

    # --- clock and deadlines -----------------------------------------------------------------

    def getCurrentTime(self) -> float:
        return time.monotonic() * 1000.0  # ms, the SDK's unit

    def packet_timeout_s(self, rx_bytes: int) -> float:
        """The wait for rx_bytes of status after the last instruction sent."""
        return self.timing.timeout_s(self.baudrate, self.transport.latency_s, self._tx_bytes, rx_bytes, self._replies)

    def setPacketTimeout(self, packet_length: int) -> None:
        self._arm(self.packet_timeout_s(packet_length))

    def setPacketTimeoutMillis(self, msec: float) -> None:
        # The SDK's millis (broadcastPing) assume a local bus; the link's round trip is extra.
        self._arm(msec / 1000.0 + 2.0 * self.transport.latency_s)

    def _arm(self, seconds: float) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = seconds * 1000.0
        self._deadline = time.monotonic() + seconds
        self._fired = False

    def isPacketTimeout(self) -> bool:
        if time.monotonic() <= self._deadline:
            return False
        if not self._fired:
            # Like the SDK, stay expired until re-armed: later readRx calls of the same
            # sync read then time out at once (docs/protocol-facts.md §4, hazard 6).
            self._fired = True
            self.packet_timeout = 0
            self.counters.timeouts += 1
        return True

    def getTimeSinceStart(self) -> float:
        return self.getCurrentTime() - self.packet_start_time

    # --- bytes -------------------------------------------------------------------------------

    def writePort(self, packet) -> int:
        raw = bytes(packet)
        frame = restuff(raw) if self.protocol_version == 2.0 else raw
        if frame != raw:
            self.counters.tx_restuffed += 1
        self._tx_bytes = len(frame)
        self._replies = replies_expected(self.protocol_version, frame)
        self.counters.transactions += 1
        try:
            written = self.transport.write(frame)
        except TransportError:
            self.is_using = False  # otherwise every later call returns COMM_PORT_BUSY
            raise
        self.counters.bytes_written += written
        # The SDK compares the count with its own (unstuffed) length.
        return len(raw) if written == len(frame) else -1

    def readPort(self, length: int) -> bytes:
        if length <= 0:
            return b""
        data = self._framer.take(length)
        if data:
            return data
        try:
            return self._wait_for(length)
        except TransportError:
            self.is_using = False
            raise

    def _wait_for(self, length: int) -> bytes:
        while True:
            left = max(0.0, self._deadline - time.monotonic())
            chunk = self.transport.read(RX_CHUNK, left)
            if chunk:
                self.counters.bytes_read += len(chunk)
                self._framer.feed(chunk)
                data = self._framer.take(length)
                if data:
                    return data
                continue  # a packet is still incomplete
            if left == 0.0 or time.monotonic() > self._deadline:
                return self._framer.flush(length)
