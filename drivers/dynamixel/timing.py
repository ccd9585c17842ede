"""How long to wait for a status packet, from what the link actually is.

The SDK waits `tx_time * n + 2 * LATENCY_TIMER + 2` ms with LATENCY_TIMER fixed at 16:
34 ms whatever the link, too long for a 1 ms FTDI timer and too short for a radio hop.
Here the wait is built from its parts:

    wire time of the instruction and of the expected replies at the baud
  + 2 x the transport's one-way latency (out and back)
  + the servos' Return Delay Time, once per expected reply
  + a margin for host scheduling
"""

from __future__ import annotations

from dataclasses import dataclass

from mobets.drivers.transport.base import BITS_PER_BYTE


@dataclass(frozen=True)
class PacketTiming:
    # Return Delay Time: register 9 (P2) / 5 (P1), 2 us per unit; MX-64 ships with 250.
    return_delay_s: float = 500e-6
    # Sleep/wake jitter is ~0.1 ms p50 and ~1 ms p99 under SCHED_OTHER (docs/performance-notes.md
    # §3); raise this on a loaded or virtualised host.
    margin_s: float = 3e-3

    def __post_init__(self) -> None:
        if self.return_delay_s < 0 or self.margin_s < 0:
            raise ValueError("return_delay_s and margin_s must be >= 0")

    def timeout_s(self, baud: int, latency_s: float, tx_bytes: int, rx_bytes: int, replies: int = 1) -> float:
        wire = (tx_bytes + rx_bytes) * BITS_PER_BYTE / baud
        return wire + 2.0 * latency_s + replies * self.return_delay_s + self.margin_s
