"""The plain SDK's transactions, repeated when they time out.

The unmodified PacketHandler gives a reply 34 ms (Protocol 1.0) or so before it calls the
transaction failed. On a shared 2-core VM an emulator's thread now and then stalls for
longer than that; a test about what the bytes say repeats a timed-out transaction rather
than fail on the host's load. A reply that is wrong, not late, still fails at once.
"""

from __future__ import annotations

import time

from dynamixel_sdk import COMM_RX_TIMEOUT

TRIES = 4


def drain(port) -> None:
    time.sleep(0.05)  # a late reply lands, and is thrown away
    port.clearPort()


class Patient:
    """A PacketHandler whose transactions are repeated when they time out."""

    def __init__(self, ph):
        self.raw = ph

    def __getattr__(self, name):
        method = getattr(self.raw, name)
        if not callable(method):
            return method

        def call(port, *args):
            for attempt in range(TRIES):
                out = method(port, *args)
                if not isinstance(out, tuple):
                    return out
                result = out[1] if len(out) == 3 else out[0]  # (value, result, error) | (result, error)
                if result != COMM_RX_TIMEOUT or attempt == TRIES - 1:
                    return out
                drain(port)

        return call

    def exchange(self, port, transaction):
        """Repeat `transaction(raw_handler)` (a request and its replies, as a list of
        results) while any of its replies timed out: a split transaction such as a
        Protocol 1.0 bulk read cannot repeat one late reply alone, since the port's
        timeout started with the request."""
        for attempt in range(TRIES):
            replies = transaction(self.raw)
            late = any(r[1] == COMM_RX_TIMEOUT for r in replies)
            if not late or attempt == TRIES - 1:
                return replies
            drain(port)
