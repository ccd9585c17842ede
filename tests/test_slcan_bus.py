"""FastSlcanBus against python-can's own slcan interface, over pyserial's loop:// port.

What it fixes is shown on the stock interface first: it reads a byte per call and drains
the port after every frame. The parsing it keeps must give the same messages, however the
bytes are chunked.
"""

from __future__ import annotations

import os
import time

import can
import pytest
from can.interfaces.slcan import slcanBus
from hypothesis import given, settings
from hypothesis import strategies as st
from mobets.drivers.wheels.can_io import open_can_bus
from mobets.drivers.wheels.slcan_bus import FastSlcanBus


def line(arbitration_id: int, data: bytes) -> bytes:
    return f"t{arbitration_id:03X}{len(data)}{data.hex().upper()}\r".encode()


# One control cycle's replies from two boards: ENCODER (8 B) and DRIVE (6 B) each.
CYCLE = [(0x181, bytes(range(8))), (0x281, bytes(range(6))), (0x182, bytes(range(8, 16))),
         (0x282, b"\x01\x02\x03\x04\x05\x06")]


class CountingPort:
    """Wraps the bus's serial port and counts the calls the fixes are about."""

    def __init__(self, port):
        self._port, self.reads, self.flushes = port, 0, 0

    def read(self, size: int = 1) -> bytes:
        self.reads += 1
        return self._port.read(size)

    def flush(self) -> None:
        self.flushes += 1
        self._port.flush()

    def __getattr__(self, name):
        return getattr(self._port, name)


def open_loop(cls):
    bus = cls(channel="loop://", sleep_after_open=0, bitrate=1_000_000)
    while bus.recv(timeout=0.01) is not None:  # the open's own commands, echoed by the loop
        pass
    bus.serialPortOrig = CountingPort(bus.serialPortOrig)
    return bus


def received(bus, n: int) -> list[tuple[int, bytes]]:
    out = []
    for _ in range(n):
        msg = bus.recv(timeout=1.0)
        assert msg is not None, f"only {len(out)} of {n} frames came back"
        out.append((msg.arbitration_id, bytes(msg.data)))
    return out


@pytest.mark.parametrize("cls", [slcanBus, FastSlcanBus])
def test_a_cycle_of_replies_parses_the_same(cls):
    bus = open_loop(cls)
    try:
        bus.serialPortOrig.write(b"".join(line(i, d) for i, d in CYCLE))
        assert received(bus, len(CYCLE)) == CYCLE
    finally:
        bus.shutdown()


def test_stock_slcan_reads_a_byte_per_call_and_ours_a_chunk():
    n_bytes = sum(len(line(i, d)) for i, d in CYCLE)
    counts = {}
    for cls in (slcanBus, FastSlcanBus):
        bus = open_loop(cls)
        try:
            bus.serialPortOrig.write(b"".join(line(i, d) for i, d in CYCLE))
            received(bus, len(CYCLE))
            counts[cls] = bus.serialPortOrig.reads
        finally:
            bus.shutdown()
    assert counts[slcanBus] >= n_bytes  # the defect: one read() per byte
    assert counts[FastSlcanBus] <= 2  # everything that had arrived, in one read


def test_stock_slcan_drains_after_every_frame_and_ours_never():
    flushes = {}
    for cls in (slcanBus, FastSlcanBus):
        bus = open_loop(cls)
        try:
            for i, d in CYCLE:
                bus.send(can.Message(arbitration_id=i, data=d, is_extended_id=False))
            flushes[cls] = bus.serialPortOrig.flushes
            assert received(bus, len(CYCLE)) == CYCLE  # sent all the same (the loop echoes them)
        finally:
            bus.shutdown()
    assert flushes[slcanBus] == len(CYCLE)
    assert flushes[FastSlcanBus] == 0


def test_a_poll_takes_the_frame_behind_a_transmit_acknowledgement():
    """recv(timeout=0) between another bus's replies: the adapter's "z\r" for our last
    transmit came first, the boards' frame right behind it. The stock bus returns None
    for the acknowledgement, leaving the frame for later; ours returns the frame."""
    polled = {}
    for cls in (slcanBus, FastSlcanBus):
        bus = open_loop(cls)
        try:
            bus.serialPortOrig.write(b"z\r" + line(*CYCLE[0]))
            time.sleep(0.01)
            msg = bus.recv(timeout=0)
            polled[cls] = None if msg is None else (msg.arbitration_id, bytes(msg.data))
        finally:
            bus.shutdown()
    assert polled[slcanBus] is None
    assert polled[FastSlcanBus] == CYCLE[0]


def test_a_poll_of_an_idle_port_does_not_wait_on_it():
    """recv(timeout=0) with nothing arrived: the loop polls the boards between the servos'
    statuses, and a poll that blocked for the port's 1 ms read timeout each time held it
    from the statuses that had come meanwhile. Nothing there, nothing read."""
    bus = open_loop(FastSlcanBus)
    try:
        port = bus.serialPortOrig
        port.reads = 0
        assert bus.recv(timeout=0) is None
        assert port.reads == 0
        port.write(line(*CYCLE[1]))
        time.sleep(0.01)
        msg = bus.recv(timeout=0)  # what has come is still taken
        assert (msg.arbitration_id, bytes(msg.data)) == CYCLE[1]
    finally:
        bus.shutdown()


frames = st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8)), min_size=1, max_size=12)


@settings(max_examples=60, deadline=None)
@given(frames=frames, cuts=st.lists(st.integers(1, 40), min_size=1, max_size=30), error_at=st.integers(-1, 11))
def test_any_chunking_gives_the_frames_in_order(frames, cuts, error_at):
    """Lines split across reads at arbitrary points (and an adapter's BEL error between
    them) come out whole, in order; a partial line waits for its end."""
    stream = b"".join(line(i, d) + (b"\a" if k == error_at else b"") for k, (i, d) in enumerate(frames))
    bus = open_loop(FastSlcanBus)
    try:
        got: list[tuple[int, bytes]] = []
        at, k = 0, 0
        while at < len(stream):
            step = cuts[k % len(cuts)]
            bus.serialPortOrig.write(stream[at:at + step])
            at, k = at + step, k + 1
            while (msg := bus.recv(timeout=0)) is not None:
                got.append((msg.arbitration_id, bytes(msg.data)))
        while len(got) < len(frames) and (msg := bus.recv(timeout=0.2)) is not None:
            got.append((msg.arbitration_id, bytes(msg.data)))
        assert got == [(i, bytes(d)) for i, d in frames]
    finally:
        bus.shutdown()


def test_open_can_bus_gives_slcan_our_bus_and_others_python_cans():
    bus = open_can_bus("slcan", "loop://", 1_000_000, sleep_after_open=0)
    try:
        assert isinstance(bus, FastSlcanBus)
    finally:
        bus.shutdown()
    bus = open_can_bus("virtual", "mobets-test", 1_000_000)
    try:
        assert not isinstance(bus, slcanBus)
    finally:
        bus.shutdown()


GARBLED = [b"t18Z80001020304050607\r", b"t1818\x9f\x00\xff01\r", b"tXYZ\r", b"t\r", b"t0\r"]


@pytest.mark.parametrize("cls", [slcanBus, FastSlcanBus])
def test_a_garbled_line_is_dropped_and_the_next_one_read(cls):
    """python-can 4.6 raises out of recv() for a line a noisy link broke (ValueError for a
    bad hex digit, CanOperationError "Could not read" for a byte that is not ASCII); ours
    drops the line, counts it, and reads the frame after it."""
    bus = open_loop(cls)
    try:
        for garbled in GARBLED:
            bus.serialPortOrig.write(garbled + line(*CYCLE[0]))
            if cls is slcanBus:
                with pytest.raises((ValueError, can.CanOperationError)):
                    bus.recv(timeout=1.0)
                return  # the defect shown; what the stock bus leaves behind is no concern here
            assert received(bus, 1) == [CYCLE[0]]
        if cls is FastSlcanBus:
            assert bus.garbled_lines == len(GARBLED)
    finally:
        bus.shutdown()


@settings(max_examples=300, deadline=None)
@given(frames=frames, noise=st.lists(st.tuples(st.integers(0, 400), st.binary(min_size=1, max_size=6)), max_size=6))
def test_bytes_garbled_anywhere_never_stop_the_reader_and_the_lines_untouched_come_through(frames, noise):
    """Random bytes inserted anywhere in a stream of replies: recv never raises, and every
    frame whose line the noise did not touch arrives, in order."""
    lines = [line(i, d) for i, d in frames]
    stream = bytearray(b"".join(lines))
    touched, offsets = set(), []
    at = 0
    for k, ln in enumerate(lines):
        offsets.append((at, at + len(ln), k))
        at += len(ln)
    for pos, junk in sorted(noise, reverse=True):
        pos = min(pos, len(stream))
        stream[pos:pos] = junk
        # the junk lands inside, or (when it holds a line end) splits, the line at pos and the next
        for start, end, k in offsets:
            if start <= pos <= end:
                touched.update({k, k + 1})
    bus = open_loop(FastSlcanBus)
    try:
        bus.serialPortOrig.write(bytes(stream))
        got = []
        while (msg := bus.recv(timeout=0.05)) is not None:
            got.append((msg.arbitration_id, bytes(msg.data)))
        intact = [(i, bytes(d)) for k, (i, d) in enumerate(frames) if k not in touched]
        it = iter(got)
        assert all(frame in it for frame in intact), (intact, got)  # a subsequence, in order
    finally:
        bus.shutdown()


class SleepsAsked:
    """Stands in for time.sleep inside python-can's slcan module: records, never waits."""

    def __init__(self):
        self.asked: list[float] = []

    def __call__(self, seconds: float) -> None:
        self.asked.append(seconds)


def test_a_bus_on_a_pseudo_terminal_does_not_wait_for_an_adapter_to_reset(monkeypatch):
    """python-can sleeps 2 s after opening, for adapters that reset on open; behind a
    pseudo-terminal (the emulator's) there is none, and the wait was most of a short
    run's start-up. Asked for explicitly, the wait is still the caller's."""
    import can.interfaces.slcan as stock

    sleeps = SleepsAsked()
    monkeypatch.setattr(stock.time, "sleep", sleeps)
    controller, device = os.openpty()
    try:
        FastSlcanBus(channel=os.ttyname(device), bitrate=1_000_000).shutdown()
        assert not [s for s in sleeps.asked if s > 0], sleeps.asked
        FastSlcanBus(channel=os.ttyname(device), bitrate=1_000_000, sleep_after_open=0.5).shutdown()
        assert 0.5 in sleeps.asked
    finally:
        os.close(controller)
        os.close(device)


@pytest.mark.parametrize("channel, adapterless", [
    ("/dev/pts/7", True), ("pty:///dev/pts/3", True), ("null://wheels", True), ("loop://", True),
    ("/dev/ttyACM0", False), ("/dev/ttyUSB1", False), ("xbee:///dev/ttyUSB0", False), ("socket://10.0.0.2:7000", False),
])
def test_only_links_without_an_adapter_skip_python_cans_wait(channel, adapterless):
    from mobets.drivers.wheels.slcan_bus import has_no_adapter

    assert has_no_adapter(channel) is adapterless
