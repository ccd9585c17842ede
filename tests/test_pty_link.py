"""The pty link: what a client wrote before the emulator stops still reaches the device."""

from __future__ import annotations

import os
import threading
import time

from mobets.firmware_mock.pty_link import PtyLink


class GatedDevice:
    """Holds on to its first packet until released, the way a busy device thread would,
    so that the next packet is still in the pty when the stop comes."""

    def __init__(self) -> None:
        self.received: list[bytes] = []
        self.first_arrived = threading.Event()
        self.release = threading.Event()

    def receive(self, data: bytes, now: float):
        self.received.append(data)
        if len(self.received) == 1:
            self.first_arrived.set()
            self.release.wait(5.0)
        return [(now, b"ok")]

    def tick(self, now: float):
        return []


def test_bytes_written_before_stop_reach_the_device():
    device = GatedDevice()
    link = PtyLink(device).start()
    fd = os.open(link.path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, b"first")
        assert device.first_arrived.wait(5.0)
        os.write(fd, b"torque off")  # waits in the pty while the device is busy
        stopper = threading.Thread(target=link.stop)
        stopper.start()
        time.sleep(0.05)  # the stop is requested while the first packet is in hand
        device.release.set()
        stopper.join(5.0)
        assert not stopper.is_alive()
        assert b"".join(device.received[1:]) == b"torque off"
    finally:
        device.release.set()
        os.close(fd)


def test_stop_with_nothing_pending_ends_the_thread():
    device = GatedDevice()
    device.release.set()
    link = PtyLink(device).start()
    link.stop()
    assert device.received == []
    assert link.error is None
    assert not link._thread.is_alive()


def test_a_fifo_link_runs_its_server_thread_alone_at_that_priority():
    """SCHED_FIFO for the thread that plays the device, or one line saying why not; never
    for the thread that started it (the emulator's physics process is spawned from there
    and must stay an ordinary process)."""
    before = os.sched_getscheduler(0)
    device = GatedDevice()
    device.release.set()
    link = PtyLink(device, fifo_priority=10).start()
    fd = os.open(link.path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, b"ping")
        assert device.first_arrived.wait(5.0)  # the thread is serving: it has asked by now
        policy = os.sched_getscheduler(link._thread.native_id)
        if link.scheduling_note is None:
            assert policy == os.SCHED_FIFO
            assert os.sched_getparam(link._thread.native_id).sched_priority == 10
        else:
            assert "SCHED_FIFO not permitted" in link.scheduling_note and policy != os.SCHED_FIFO
        assert os.sched_getscheduler(0) == before
    finally:
        os.close(fd)
        link.stop()


def test_a_link_without_a_priority_leaves_its_thread_alone():
    device = GatedDevice()
    device.release.set()
    link = PtyLink(device).start()
    fd = os.open(link.path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, b"ping")
        assert device.first_arrived.wait(5.0)
        assert os.sched_getscheduler(link._thread.native_id) == os.sched_getscheduler(0)
        assert link.scheduling_note is None
    finally:
        os.close(fd)
        link.stop()


class EmptiedAfterTheCheck(list):
    """The interleaving, made certain: the serving thread pops the last reply just after
    the asking thread saw the queue non-empty."""

    def __bool__(self) -> bool:
        was = len(self) > 0
        self.clear()
        return was


def test_another_thread_asks_for_pending_input_while_the_link_empties_its_queue():
    """Lock-step asks the wheel boards' link, from the servos' thread, whether replies are
    still due, while that link's own thread pops its queue. Asked between the emptiness
    check and the first item's read, the queue raised IndexError in the asking thread: the
    servos' link died mid-run and its host read an ended pty (the 'known lock-step link
    loss', 2 of 8 runs with two of a campaign's lock-step runs at once)."""
    link = PtyLink(GatedDevice())
    try:
        link._pending = [(time.monotonic(), 0, b"x")]
        assert link.input_pending(0.01)  # a reply due now is pending
        link._pending = [(time.monotonic() + 60.0, 0, b"x")]
        assert not link.input_pending(0.01)  # one due in a minute (a delay fault's) is not waited for
        link._pending = EmptiedAfterTheCheck([(time.monotonic(), 0, b"x")])
        link.input_pending(0.01)  # emptied between a check and a read: whatever it says, it does not raise
    finally:
        os.close(link.master)
