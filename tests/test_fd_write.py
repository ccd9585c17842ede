"""write_all: a whole packet to a tty fd, waiting only for real back-pressure.

pyserial 3.5's Serial.write reports a write timeout for bytes that went out when the
process is preempted for longer than the timeout between its os.write and its clock check
(what ended real-time runs with "CanOperationError: Could not write to serial device" on
a loaded host). The first test shows that on the pinned pyserial; the others show that
write_all and both of our writers (the servos' transport, FastSlcanBus) do not, and that
a tty that really has no room is waited for and then reported.
"""

from __future__ import annotations

import itertools
import os
import select
import threading
import time
import tty

import can
import pytest
import serial
import serial.serialutil
from mobets.drivers.transport import WriteStalled, fd_write, make_transport
from mobets.drivers.transport.fd_write import write_all
from mobets.drivers.wheels.slcan_bus import FastSlcanBus


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        os.close(fd)


def preempted_clock(step_s: float = 1.0):
    """A clock that moves on by step_s at every look: as if the process lost its core
    for that long between any two of its lines."""
    ticks = itertools.count()
    start = time.monotonic()
    return lambda: start + step_s * next(ticks)


def read_all(fd: int, n: int, timeout_s: float = 1.0) -> bytes:
    got, give_up = b"", time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < give_up:
        got += os.read(fd, n - len(got))
    return got


def test_pyserial_reports_a_timeout_for_a_write_that_went_out(pty_pair, monkeypatch):
    master, path = pty_pair
    port = serial.Serial(path, 1_000_000, timeout=0, write_timeout=0.01)
    try:
        monkeypatch.setattr(serial.serialutil.Timeout, "TIME", staticmethod(preempted_clock()))
        with pytest.raises(serial.SerialTimeoutException):
            port.write(b"t0801\r")
        assert read_all(master, 6) == b"t0801\r"  # the bytes were sent all the same
    finally:
        port.close()


def test_write_all_returns_once_the_kernel_took_everything_whatever_the_clock(pty_pair, monkeypatch):
    master, path = pty_pair
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        monkeypatch.setattr(fd_write, "_clock", preempted_clock())
        assert write_all(fd, b"\xff\xff\xfd\x00", 0.01) == 4
        assert read_all(master, 4) == b"\xff\xff\xfd\x00"
    finally:
        os.close(fd)


def fill(fd: int) -> int:
    """Write until the tty has had no room for 50 ms (the kernel moves a pty's bytes on
    to the other side's buffer a little after a write); returns the bytes it took."""
    taken, full_since = 0, None
    while full_since is None or time.monotonic() - full_since < 0.05:
        try:
            taken += os.write(fd, b"x" * 4096)
            full_since = None
        except BlockingIOError:
            full_since = full_since or time.monotonic()
            time.sleep(0.005)
    return taken


def test_write_all_waits_for_room_and_reports_what_did_not_go_out(pty_pair):
    master, path = pty_pair
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        queued = fill(fd)
        began = time.monotonic()
        assert write_all(fd, b"y" * 100, 0.05) < 100  # nobody reads: no room for it all
        assert time.monotonic() - began >= 0.05

        def drain_later():
            time.sleep(0.02)
            read_all(master, queued, 2.0)

        reader = threading.Thread(target=drain_later)
        reader.start()
        assert write_all(fd, b"z" * 100, 2.0) == 100  # room came within the timeout
        reader.join()
    finally:
        os.close(fd)


def test_the_servos_transport_raises_write_stalled_when_the_device_takes_nothing(pty_pair, monkeypatch):
    master, path = pty_pair
    monkeypatch.setattr("mobets.drivers.transport.serial_port.WRITE_TIMEOUT_S", 0.05)
    transport = make_transport("pty://" + path, 1_000_000)
    transport.open()
    try:
        fill(transport.fileno())
        with pytest.raises(WriteStalled, match="not taking data"):
            transport.write(b"\xff" * 64)
    finally:
        transport.close()


def test_fast_slcan_sends_a_frame_the_kernel_took_even_when_preempted(pty_pair, monkeypatch):
    master, path = pty_pair
    bus = FastSlcanBus(channel=path, sleep_after_open=0, bitrate=1_000_000)
    try:
        # the open's own commands, all of them: a pty hands the master what the slave wrote
        # a little later, and one read can leave the last "O\r" for the frame's read (CI saw it)
        _drain(master)
        monkeypatch.setattr(serial.serialutil.Timeout, "TIME", staticmethod(preempted_clock()))
        monkeypatch.setattr(fd_write, "_clock", preempted_clock())
        bus.send(can.Message(arbitration_id=0x080, data=b"\x01", is_extended_id=False), timeout=0.01)
        assert read_all(master, 8) == b"t080101\r"
    finally:
        bus.shutdown()


def fill_to_the_byte(fd: int) -> None:
    """fill(), then byte by byte: a tty with no room for 4 KiB may still take a short line."""
    fill(fd)
    full_since = None
    while full_since is None or time.monotonic() - full_since < 0.05:
        try:
            os.write(fd, b"x")
            full_since = None
        except BlockingIOError:
            full_since = full_since or time.monotonic()
            time.sleep(0.005)


def _frame(k: int) -> can.Message:
    return can.Message(arbitration_id=0x200 + k, data=bytes([k]), is_extended_id=False)


def _drain(master: int) -> bytes:
    got = b""
    while True:
        ready = select.select([master], [], [], 0.05)[0]
        if not ready:
            return got
        got += os.read(master, 65536)


def test_fast_slcan_rides_out_a_full_adapter_buffer_and_sends_what_waited_first(pty_pair):
    """Back-pressure, not a dead bus: frames the adapter has no room for wait, in order,
    ahead of the next; nothing is lost or cut, and the write that finds a backlog does not
    block the loop."""
    master, path = pty_pair
    bus = FastSlcanBus(channel=path, sleep_after_open=0, bitrate=1_000_000, backlog_limit_s=5.0)
    try:
        _drain(master)  # the open's own commands
        fill_to_the_byte(bus.serialPortOrig.fd)
        for k in range(3):
            bus.send(_frame(k), timeout=0.01)
        assert bus.writes_deferred >= 2
        stream = _drain(master)
        bus.send(_frame(3), timeout=0.01)  # room again: the backlog goes out, then this one
        stream += _drain(master)
        lines = stream.replace(b"x", b"").split(b"\r")
        assert lines[:4] == [b"t%03X1%02X" % (0x200 + k, k) for k in range(4)], lines[:5]
    finally:
        bus.shutdown()


def test_fast_slcan_fails_a_backlog_older_than_its_limit_with_the_reason(pty_pair):
    master, path = pty_pair
    bus = FastSlcanBus(channel=path, sleep_after_open=0, bitrate=1_000_000, backlog_limit_s=0.05)
    try:
        _drain(master)
        fill_to_the_byte(bus.serialPortOrig.fd)
        bus.send(_frame(0), timeout=0.01)
        time.sleep(0.06)
        with pytest.raises(can.CanOperationError, match="has taken no bytes for"):
            bus.send(_frame(1), timeout=0.01)
    finally:
        bus.shutdown()
