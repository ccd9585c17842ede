"""The devices' command log to the physics (firmware_mock/command_log.py): each frame takes
the command in force at its own time, and a reader in another process never takes a
half-written one."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.firmware_mock.command_log import GUARD, CommandLog

CTX = mp.get_context("spawn")
SIZE = 3


def _filled(stamps: list[float], depth: int) -> CommandLog:
    log = CommandLog(CTX, SIZE, depth=depth)
    for k, stamp in enumerate(stamps):
        log.write(np.full(SIZE, float(k)), stamp=stamp)
    return log


def test_nothing_written_reads_nothing():
    log, out = CommandLog(CTX, SIZE), np.full(SIZE, -1.0)
    assert not log.written() and not log.read(out) and not log.read_at(1.0, out)
    assert np.all(out == -1.0)


def test_a_frame_takes_the_command_given_at_or_before_its_time():
    log, out = _filled([1.0, 2.0, 3.0], depth=16), np.empty(SIZE)
    for t, k in ((2.5, 1), (2.0, 1), (1.999, 0), (9.0, 2)):
        assert log.read_at(t, out) and np.all(out == k), (t, out)
    assert log.read(out) and np.all(out == 2)


@settings(max_examples=200, deadline=None)
@given(steps=st.lists(st.floats(0.0, 5e-3), min_size=1, max_size=80), at=st.floats(-1e-3, 0.5),
       depth=st.sampled_from([GUARD + 4, 32, 512]))
def test_read_at_is_the_latest_command_stamped_by_then_among_those_kept(steps, at, depth):
    stamps = list(np.cumsum(steps))  # the devices' clock never goes back
    log, out = _filled(stamps, depth), np.empty(SIZE)
    kept = range(max(0, len(stamps) - (depth - GUARD)), len(stamps))
    in_force = [k for k in kept if stamps[k] <= at]
    expected = in_force[-1] if in_force else kept[0]  # older than all kept: the oldest
    assert log.read_at(at, out) and np.all(out == expected)


WRITES = 20_000


def _writer(log: CommandLog, go) -> None:
    go.wait()
    v = np.empty(log.size)
    for k in range(1, WRITES + 1):
        v[:] = k
        log.write(v, stamp=float(k))


def test_a_reader_in_another_process_never_takes_a_half_written_command():
    """A writer fills entry k with k and stamps it k, as fast as it can, round a short ring:
    every read, of the latest or of one in the past, is one k throughout, and the latest
    never goes back."""
    log, go = CommandLog(CTX, 64, depth=64), CTX.Event()
    proc = CTX.Process(target=_writer, args=(log, go))
    proc.start()
    out, latest, reads, torn = np.empty(64), 0.0, 0, 0
    try:
        go.set()
        give_up = time.monotonic() + 60.0  # a writer that died before its first write
        while (proc.is_alive() or reads == 0) and time.monotonic() < give_up:
            if not log.written():
                continue
            log.read(out)
            torn += int(np.any(out != out[0]))
            assert out[0] >= latest
            latest = out[0]
            log.read_at(latest - 5.0, out)
            torn += int(np.any(out != out[0]))
            reads += 1
    finally:
        proc.join(30)
    assert torn == 0 and reads > 0
    assert log.read(out) and np.all(out == WRITES)
