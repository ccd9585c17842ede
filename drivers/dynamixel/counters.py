"""What a port has seen, for metrics: counted by the port and its framers, read by anyone."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class PortCounters:
    transactions: int = 0  # instruction packets written
    bytes_written: int = 0  # on the link, after re-stuffing
    bytes_read: int = 0
    timeouts: int = 0  # packet deadlines that expired
    crc_errors: int = 0  # frames whose CRC (P2) or checksum (P1) failed
    tx_restuffed: int = 0  # instruction packets the SDK had left unstuffed
    rx_reframed: int = 0  # status packets re-framed so the SDK's removeStuffing gets them right
    rx_unfixable: int = 0  # status packets no re-framing could protect (passed on as received)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)
