"""xbee:// — a Dynamixel or slcan byte stream carried by a pair of Zigbee radios.

    xbee:///dev/ttyUSB0?mode=transparent             bytes pass through the radio (AP=0)
    xbee:///dev/ttyUSB0?mode=api&remote=<64-bit hex>  API mode (AP=1; &escaped=1 for AP=2)

options: hops (1), ro (transparent packetization timeout, 3 character times), max_payload
(84: the unicast limit without fragmentation or encryption), remote_baud (the far radio's
UART; defaults to baud), tx_options (0), and the serial:// options (latency_ms, exclusive).

In API mode a write becomes 0x10 Transmit Requests of at most max_payload bytes, reads
come from 0x90 Receive Packets sent by the remote, and 0x8B Transmit Status frames are
matched to their request by frame ID: a failure raises XBeeDeliveryError on the next
read or write (reads see it while waiting for the reply that will now never come).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

from digi.xbee.models.address import XBee64BitAddress
from digi.xbee.models.status import TransmitStatus
from digi.xbee.packets.common import ReceivePacket, TransmitStatusPacket
from mobets.drivers.transport.base import BITS_PER_BYTE, Transport
from mobets.drivers.transport.errors import InvalidTransportUrl, XBeeDeliveryError
from mobets.drivers.transport.serial_port import (
    SERIAL_OPTIONS,
    SerialConfig,
    SerialTransport,
)
from mobets.drivers.transport.url import TransportUrl, flag, number
from mobets.drivers.transport.xbee_frames import ApiFrameReader, chunks, transmit_frame

XBEE_OPTIONS = SERIAL_OPTIONS | {"mode", "remote", "escaped", "hops", "ro", "max_payload", "remote_baud", "tx_options"}
TX_REQUEST_OVERHEAD = 18  # 7E, length(2), type, frame ID, dest64(8), dest16(2), radius, options, checksum


@dataclass(frozen=True)
class XBeeLinkModel:
    """What one direction of a radio hop costs beyond the host UART's own wire time.

    The air figures are arithmetic from the 802.15.4 PHY (docs/performance-notes.md §2):
    per frame ~33 B of PHY..APS headers, the MAC ACK and a mean CSMA backoff, about 2.8 ms,
    plus 32 us per payload byte at 250 kbps. No measured per-hop latency was found
    (docs/protocol-facts.md §6), so treat this as an estimate and override latency_ms once
    the link has been measured.
    """

    air_bps: float = 250_000.0
    frame_overhead_s: float = 2.8e-3
    max_payload: int = 84
    hops: int = 1
    ro_chars: int = 3

    def one_way_s(self, host_baud: int, remote_baud: int, transparent: bool) -> float:
        # A full frame is the conservative case: a Dynamixel packet seldom exceeds one.
        packetize = self.ro_chars * BITS_PER_BYTE / host_baud if transparent else 0.0
        api_frame = 0.0 if transparent else TX_REQUEST_OVERHEAD * BITS_PER_BYTE / host_baud
        air = self.hops * (self.frame_overhead_s + self.max_payload * 8 / self.air_bps)
        far_uart = self.max_payload * BITS_PER_BYTE / remote_baud
        return packetize + api_frame + air + far_uart


@dataclass(frozen=True)
class XBeeConfig:
    serial: SerialConfig
    mode: Literal["transparent", "api"] = "transparent"
    remote: str | None = None  # 16 hex digits, API mode only
    escaped: bool = False  # AP=2
    link: XBeeLinkModel = field(default_factory=XBeeLinkModel)
    remote_baud: int | None = None
    tx_options: int = 0

    @classmethod
    def from_url(cls, url: TransportUrl) -> XBeeConfig:
        url.check_options(XBEE_OPTIONS)
        mode = url.option("mode", "transparent")
        if mode not in ("transparent", "api"):
            raise InvalidTransportUrl(url.text, f"mode={mode!r} must be 'transparent' or 'api'")
        remote = url.option("remote")
        if mode == "api":
            if remote is None:
                raise InvalidTransportUrl(
                    url.text, "API mode needs the remote radio: add &remote=<16 hex digits> (its SH+SL)"
                )
            if len(remote) != 16 or any(c not in "0123456789abcdefABCDEF" for c in remote):
                raise InvalidTransportUrl(url.text, f"remote={remote!r} must be 16 hex digits (the radio's SH+SL)")
        link = XBeeLinkModel(
            hops=int(number(url, "hops", 1, minimum=1)),
            ro_chars=int(number(url, "ro", 3)),
            max_payload=int(number(url, "max_payload", 84, minimum=1)),
        )
        remote_baud = number(url, "remote_baud", None, minimum=1)
        return cls(
            serial=SerialConfig.from_url(url.without(XBEE_OPTIONS - SERIAL_OPTIONS)),
            mode=mode,
            remote=remote.upper() if remote else None,
            escaped=flag(url, "escaped", False),
            link=link,
            remote_baud=None if remote_baud is None else int(remote_baud),
            tx_options=int(number(url, "tx_options", 0)),
        )


def from_url(url: TransportUrl, baud: int) -> Transport:
    config = XBeeConfig.from_url(url)
    cls = XBeeApiTransport if config.mode == "api" else XBeeTransparentTransport
    return cls(config, baud, url.text)


class XBeeTransparentTransport(SerialTransport):
    """AP=0: the radio is a wire with a delay; only the latency estimate differs."""

    def __init__(self, config: XBeeConfig, baud: int, url: str | None = None):
        super().__init__(config.serial, baud, url)
        self.xbee = config

    def _estimate_latency_s(self) -> float:
        far = self.xbee.remote_baud or self.baud
        return self.xbee.link.one_way_s(self.baud, far, transparent=True)


class XBeeApiTransport(Transport):
    def __init__(self, config: XBeeConfig, baud: int, url: str | None = None):
        super().__init__(url or config.serial.path, baud, config.serial.latency_s)
        self.xbee = config
        self.remote = XBee64BitAddress.from_hex_string(config.remote)
        self._link = SerialTransport(config.serial, baud)
        self.real_uart = self._link.real_uart
        self._reader = ApiFrameReader(config.escaped)
        self._rx = bytearray()
        self._pending: dict[int, int] = {}  # frame ID -> payload bytes awaiting 0x8B
        self._failure: XBeeDeliveryError | None = None
        self._next_id = 1
        self.frames_sent = 0
        self.frames_ignored = 0  # other frame types, or 0x90 from another radio

    # --- the radio protocol --------------------------------------------------------------

    def _frame_id(self) -> int:
        fid = self._next_id
        self._next_id = fid % 255 + 1  # 1..255: ID 0 would tell the radio to send no status
        return fid

    def _handle(self, packets: list) -> None:
        for p in packets:
            if isinstance(p, ReceivePacket) and p.x64bit_source_addr == self.remote:
                self._rx += p.rf_data or b""
            elif isinstance(p, TransmitStatusPacket):
                self._pending.pop(p.frame_id, None)
                status = p.transmit_status
                if status is not TransmitStatus.SUCCESS and self._failure is None:
                    code = status.code if status not in (None, TransmitStatus.UNKNOWN) else p.get_frame_spec_data()[5]
                    desc = status.description if status is not None else "unknown status"
                    self._failure = XBeeDeliveryError(self.url, self.xbee.remote, p.frame_id, code, desc)
            else:
                self.frames_ignored += 1

    def _pump(self, timeout: float | None) -> None:
        data = self._link.read(4096, timeout)
        if data:
            self._handle(self._reader.feed(data))

    def _raise_failure(self) -> None:
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure

    @property
    def pending_status(self) -> int:
        """Transmit Requests whose 0x8B status has not come back yet."""
        return len(self._pending)

    # --- Transport -----------------------------------------------------------------------

    def _open(self) -> tuple[str, ...]:
        self._link.open()
        return self._link.warnings

    def _close(self) -> None:
        self._link.close()
        self._rx.clear()
        self._pending.clear()

    def _write(self, data: bytes) -> int:
        self._pump(0.0)  # a failure that has already arrived is reported before new sends
        self._raise_failure()
        for chunk in chunks(data, self.xbee.link.max_payload):
            fid = self._frame_id()
            self._link.write(transmit_frame(fid, self.remote, chunk, self.xbee.escaped, self.xbee.tx_options))
            self._pending[fid] = len(chunk)
            self.frames_sent += 1
        return len(data)

    def _read(self, n: int, timeout: float | None) -> bytes:
        # Payload that has arrived is handed out before a failure reported after it.
        if self._rx:
            return self._take(n)
        self._raise_failure()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            self._pump(left)
            if self._rx:
                return self._take(n)
            self._raise_failure()
            if left == 0.0:
                return b""

    def _take(self, n: int) -> bytes:
        out = bytes(self._rx[:n])
        del self._rx[:n]
        return out

    def _in_waiting(self) -> int:
        if self._link.in_waiting:
            self._pump(0.0)
        return len(self._rx)

    def _reset_input(self) -> None:
        # The SDK clears input before every send. Received data goes, but 0x8B statuses are
        # link control: read them first, or a failed write-only send would never be told.
        while self._link.in_waiting:
            self._pump(0.0)
        self._rx.clear()

    def _set_baud(self, baud: int) -> None:
        self._link.baud = baud

    def _estimate_latency_s(self) -> float:
        far = self.xbee.remote_baud or self.baud
        return self.xbee.link.one_way_s(self.baud, far, transparent=False)
