"""Link models between the host and a bus, as endpoint wrappers.

A direct serial link needs nothing here: the Dynamixel bus already times its replies by
wire time at the baud and each servo's return delay, and the SLCAN adapter by CAN bit
time. A Zigbee (XBee) link adds what the radios do (docs/protocol-facts.md §6,
docs/performance-notes.md §2): each direction waits for the radio's packetization and
the air (a fixed latency), carries at most the measured throughput, and may lose a
frame outright.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from mobets.firmware_mock.pty_link import Endpoint, Output


@dataclass(frozen=True)
class XbeeLinkConfig:
    latency_s: float = 0.006  # one way: host UART, packetization, air, remote UART
    throughput_bps: float = 35_000.0  # Digi's figure for one ZB hop, no security
    loss: float = 0.0  # probability that a frame (a reply chunk) never arrives
    seed: int = 1

    def one_way_s(self, n_bytes: int) -> float:
        """How long n_bytes take across, on an idle link: what a host must wait for."""
        return self.latency_s + 8 * n_bytes / self.throughput_bps


class XbeeLink:
    """Delays requests and replies by the radio link, and loses some replies."""

    def __init__(self, inner: Endpoint, config: XbeeLinkConfig = XbeeLinkConfig()):
        self.inner, self.config = inner, config
        self._rng = random.Random(config.seed)
        self._air_free_at = 0.0
        self.lost = 0

    def _carry(self, start: float, n: int) -> float:
        begin = max(start, self._air_free_at)
        self._air_free_at = begin + 8 * n / self.config.throughput_bps
        return self._air_free_at + self.config.latency_s

    def receive(self, data: bytes, now: float) -> Output:
        arrival = self._carry(now, len(data))
        return self._deliver(self.inner.receive(data, arrival))

    def tick(self, now: float) -> Output:
        return self._deliver(self.inner.tick(now))

    def _deliver(self, output: Output) -> Output:
        out: Output = []
        for when, data in output:
            if self.config.loss and self._rng.random() < self.config.loss:
                self.lost += 1
                continue
            out.append((self._carry(when, len(data)), data))
        return out
