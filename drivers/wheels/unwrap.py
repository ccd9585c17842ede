"""A wrapping hardware counter made continuous.

The boards' encoder counter is 32 bits and wraps. Between two reads the true change is
small (a wheel cannot turn 2^31 counts, ~179 000 turns, in one period), so the modular
difference taken into [-2^31, 2^31) is the change, whichever way the counter wrapped.
"""

from __future__ import annotations

COUNTER_BITS = 32


def to_signed(raw: int, bits: int = COUNTER_BITS) -> int:
    """The counter's bits read as two's complement."""
    raw &= (1 << bits) - 1
    return raw - (1 << bits) if raw >> (bits - 1) else raw


def wrapped_delta(previous: int, current: int, bits: int = COUNTER_BITS) -> int:
    """current - previous modulo 2^bits, in [-2^(bits-1), 2^(bits-1))."""
    half = 1 << (bits - 1)
    return ((current - previous + half) % (1 << bits)) - half


class CounterUnwrapper:
    """Raw counter readings in, a continuous count out.

    The first reading starts the continuous count at the counter read as signed, so a
    board that powered up where the host expects zero reads zero, and a few counts
    backwards read negative rather than 4 billion.
    """

    def __init__(self, bits: int = COUNTER_BITS):
        self.bits = bits
        self._raw: int | None = None
        self._count = 0

    @property
    def count(self) -> int | None:
        return None if self._raw is None else self._count

    def update(self, raw: int) -> int:
        if self._raw is None:
            self._count = to_signed(raw, self.bits)
        else:
            self._count += wrapped_delta(self._raw, raw, self.bits)
        self._raw = raw & ((1 << self.bits) - 1)
        return self._count

    def reset(self) -> None:
        self._raw = None
        self._count = 0
