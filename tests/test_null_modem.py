"""The in-process null modem: the host's Transport to a device-side endpoint, with a fault
manipulator. Property tests on what arrives, when, and what the manipulator changes."""

from __future__ import annotations

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.drivers.transport import PortNotFound, open_transport
from mobets.drivers.transport.null_modem import NullModem


class Echo:
    """Answers each chunk with its bytes reversed, `delay_s` later; ticks say nothing."""

    def __init__(self, delay_s: float = 0.0):
        self.delay_s = delay_s
        self.received: list[bytes] = []

    def receive(self, data: bytes, now: float):
        self.received.append(data)
        return [(now + self.delay_s, data[::-1])]

    def tick(self, now: float):
        return []


class Heartbeat(Echo):
    def tick(self, now: float):
        return [(now, b"H")]


chunks = st.lists(st.binary(min_size=1, max_size=40), min_size=1, max_size=12)


@settings(max_examples=100, deadline=None)
@given(chunks, st.integers(min_value=1, max_value=64))
def test_every_reply_arrives_whole_and_in_order_whatever_the_read_size(sent, size):
    with NullModem(Echo()) as modem, open_transport(modem.url) as link:
        for chunk in sent:
            link.write(chunk)
        expected = b"".join(c[::-1] for c in sent)
        got = bytearray()
        while len(got) < len(expected):
            piece = link.read(size, 0.0)
            assert piece and len(piece) <= size
            got += piece
        assert bytes(got) == expected and link.read(1, 0.0) == b""


@settings(max_examples=50, deadline=None)
@given(chunks, st.sets(st.integers(min_value=0, max_value=11)))
def test_the_manipulator_drops_exactly_the_replies_it_is_told_to(sent, dropped):
    count = iter(range(10**6))

    def lose_some(direction: str, chunk: bytes) -> bytes:
        return b"" if direction == "rx" and next(count) in dropped else chunk

    endpoint = Echo()
    with NullModem(endpoint, lose_some) as modem, open_transport(modem.url) as link:
        for chunk in sent:
            link.write(chunk)
        expected = b"".join(c[::-1] for k, c in enumerate(sent) if k not in dropped)
        assert link.read(10_000, 0.0) == expected
    assert endpoint.received == sent  # the host's bytes all reached the device


def test_a_corrupting_manipulator_changes_what_the_device_hears():
    endpoint = Echo()
    flip = lambda direction, chunk: bytes([chunk[0] ^ 0xFF]) + chunk[1:] if direction == "tx" else chunk  # noqa: E731
    with NullModem(endpoint, flip) as modem, open_transport(modem.url) as link:
        link.write(b"\x00\x01")
        assert endpoint.received == [b"\xff\x01"]


def test_a_late_reply_is_not_there_before_its_time_and_a_read_waits_for_it():
    endpoint = Echo(delay_s=0.05)
    with NullModem(endpoint) as modem, open_transport(modem.url) as link:
        start = time.monotonic()
        link.write(b"ab")
        assert link.read(2, 5.0) == b"ba"
        assert time.monotonic() - start >= 0.05  # not before its time
        endpoint.delay_s = 60.0  # far beyond any stall of this machine
        link.write(b"cd")
        assert link.in_waiting == 0 and link.read(2, 0.0) == b""
        assert link.read(2, 0.01) == b""  # a timeout shorter than the reply's wait


def test_reset_input_drops_what_has_arrived_but_not_what_is_on_its_way():
    endpoint = Echo(delay_s=0.0)
    with NullModem(endpoint) as modem, open_transport(modem.url) as link:
        link.write(b"old")
        endpoint.delay_s = 0.5  # still on its way at the reset, whatever this machine stalls
        link.write(b"new")
        link.reset_input_buffer()
        assert link.read(3, 5.0) == b"wen"


def test_the_endpoints_timer_output_reaches_the_host():
    with NullModem(Heartbeat()) as modem, open_transport(modem.url) as link:
        assert link.read(1, 0.5) == b"H"


def test_a_modem_that_is_not_open_is_a_missing_port():
    with NullModem(Echo()) as modem:
        url = modem.url
    with pytest.raises(PortNotFound, match="no null modem"):
        open_transport(url)
    with NullModem(Echo(), name="arm"), pytest.raises(ValueError, match="already open"):
        NullModem(Echo(), name="arm")
