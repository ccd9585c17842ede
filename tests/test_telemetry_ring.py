"""TelemetryRing: the single-producer, single-consumer ring in shared memory between the
loop's process and the parent. Order, wrap-around, a full ring that drops and counts
instead of blocking, pop(limit), another process attached by name, and the loop itself
dropping (and counting) rows when nobody drains the ring."""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from loop_helpers import PlantHardware, ring_child

from mobets.core.control.law import make_controller
from mobets.loop.control_loop import ControlLoop
from mobets.loop.rows import SLICES, WIDTH
from mobets.core.model.dynamics import ReducedDynamics
from mobets.telemetry.ring import TelemetryRing


@pytest.fixture()
def ring_factory():
    made = []

    def make(capacity, width=3):
        r = TelemetryRing.create(capacity, width)
        made.append(r)
        return r

    yield make
    for r in made:
        if hasattr(r, "_data"):
            r.close()


def row(i, width=3):
    return np.arange(width, dtype=float) + 10.0 * i


def test_pop_returns_rows_oldest_first_and_empties(ring_factory):
    r = ring_factory(8)
    for i in range(5):
        assert r.push(row(i)) is True
    got = r.pop()
    assert got.shape == (5, 3)
    np.testing.assert_array_equal(got, np.array([row(i) for i in range(5)]))
    assert r.pop().shape == (0, 3)
    assert r.dropped == 0


def test_pop_is_a_copy_not_a_view_of_the_slots(ring_factory):
    r = ring_factory(2)
    r.push(row(0))
    got = r.pop()
    r.push(row(1))
    r.push(row(2))  # reuses slot 0
    np.testing.assert_array_equal(got[0], row(0))


def test_wrap_around_keeps_order(ring_factory):
    r = ring_factory(4)
    seen = []
    for i in range(23):  # many times round a 4-slot ring, popping 3 at a time at most
        assert r.push(row(i))
        if i % 3 == 2:
            seen.extend(r.pop(limit=3))
    seen.extend(r.pop())
    np.testing.assert_array_equal(np.array(seen), np.array([row(i) for i in range(23)]))
    assert r.dropped == 0


def test_a_full_ring_drops_the_new_row_counts_it_and_never_blocks(ring_factory):
    r = ring_factory(4)
    results = [r.push(row(i)) for i in range(10)]
    assert results == [True] * 4 + [False] * 6
    assert r.dropped == 6
    # What is kept is the oldest rows: the producer never overwrites unread data.
    np.testing.assert_array_equal(r.pop(), np.array([row(i) for i in range(4)]))
    assert r.push(row(99)) is True  # room again
    np.testing.assert_array_equal(r.pop(), [row(99)])
    assert r.dropped == 6


def test_pop_limit(ring_factory):
    r = ring_factory(16)
    for i in range(10):
        r.push(row(i))
    np.testing.assert_array_equal(r.pop(limit=3), np.array([row(i) for i in range(3)]))
    np.testing.assert_array_equal(r.pop(limit=0), np.empty((0, 3)))
    np.testing.assert_array_equal(r.pop(limit=100), np.array([row(i) for i in range(3, 10)]))


def test_another_process_attached_by_name_sees_the_rows_and_its_own_pushes_come_back(ring_factory):
    r = ring_factory(8, width=WIDTH)
    for i in range(6):
        r.push(np.full(WIDTH, float(i)))
    r.push(np.full(WIDTH, 6.0))
    ctx = mp.get_context("spawn")  # as mobets.loop.process starts the loop
    parent, child = ctx.Pipe()
    p = ctx.Process(target=ring_child, args=(r.name, r.capacity, r.width, child, 5))
    p.start()
    child.close()
    try:
        assert parent.poll(60), "the child did not answer"
        rows, dropped = parent.recv()
        assert parent.recv() == "pushed"
    finally:
        p.join(timeout=30)
    assert p.exitcode == 0
    np.testing.assert_array_equal(np.array(rows), np.array([np.full(WIDTH, float(i)) for i in range(7)]))
    assert dropped == 0
    # The child popped (its read index is ours) and pushed 5 rows we now see.
    back = r.pop()
    np.testing.assert_array_equal(back, np.array([np.full(WIDTH, 1000.0 + i) for i in range(5)]))
    # The segment outlives the attached process: the owner still uses it.
    r.push(np.full(WIDTH, 7.0))
    assert r.pop().shape == (1, WIDTH)


def test_attach_then_close_does_not_unlink(ring_factory):
    r = ring_factory(4)
    other = TelemetryRing.attach(r.name, 4, 3)
    other.push(row(1))
    other.close()
    np.testing.assert_array_equal(r.pop(), [row(1)])
    again = TelemetryRing.attach(r.name, 4, 3)  # still there
    again.close()


ops = st.lists(st.one_of(st.tuples(st.just("push"), st.integers(1, 6)),
                         st.tuples(st.just("pop"), st.one_of(st.none(), st.integers(0, 5)))),
               max_size=80)


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 7), ops)
def test_any_interleaving_keeps_fifo_order_and_accounts_for_every_row(capacity, operations):
    r = TelemetryRing.create(capacity, 2)
    try:
        model: deque[int] = deque()
        pushed = delivered = model_dropped = 0
        last = -1
        for op, arg in operations:
            if op == "push":
                for _ in range(arg):
                    ok = r.push(np.array([pushed, -pushed], dtype=float))
                    assert ok == (len(model) < capacity)
                    if ok:
                        model.append(pushed)
                    else:
                        model_dropped += 1
                    pushed += 1
            else:
                got = r.pop(limit=arg)
                want = [model.popleft() for _ in range(len(model) if arg is None else min(arg, len(model)))]
                assert got[:, 0].astype(int).tolist() == want
                np.testing.assert_array_equal(got[:, 1], -got[:, 0])  # whole rows, never torn
                for k in want:
                    assert k > last  # FIFO: what is delivered is in push order
                    last = k
                delivered += len(want)
            pending = len(model)
            assert r.dropped == model_dropped == pushed - delivered - pending
    finally:
        r.close()


# -- the loop against a consumer that never drains ---------------------------------------------

@pytest.fixture()
def keep_signal_handlers():
    """ControlLoop ignores SIGINT/SIGTERM while it shuts down; give the test process its own back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


@pytest.mark.usefixtures("keep_signal_handlers")
def test_a_stalled_consumer_makes_the_loop_drop_and_count_rows_but_never_stall(cfg, scenario, robot, reference):
    rate, n = 250.0, 60
    samples = reference.sample(np.arange(n) / rate)
    hw = PlantHardware(cfg, scenario)
    ring = TelemetryRing.create(8, WIDTH)  # never popped while the loop runs
    try:
        loop = ControlLoop(hw, make_controller("eso-nftsm", cfg, ReducedDynamics(robot)), samples, robot, ring,
                           rate, lockstep=True)
        result = loop.run()
        assert result.exit == "completed", result.exit_reason
        assert result.ticks == n  # every tick ran ...
        assert hw.calls["write"] == n
        assert ring.dropped == n - 8  # ... and every row past the ring's room was counted
        kept = ring.pop()
        np.testing.assert_allclose(kept[:, SLICES["t"]][:, 0], np.arange(8) / rate)  # the first 8 were kept
    finally:
        ring.close()


def test_a_row_whose_index_is_seen_before_the_row_itself_waits_for_the_next_pop():
    """On a weakly ordered machine the consumer may see the producer's new write index
    before the row's own stores: the slot's sequence number, stored after the row, keeps
    the consumer off that slot until it is whole."""
    ring = TelemetryRing.create(8, 3)
    try:
        for k in range(3):
            ring.push(np.full(3, float(k)))
        # The 4th row as a reader on aarch64 may see it: the index moved on, the row half
        # written and its sequence number not yet.
        ring._data[3, 0] = 3.0
        ring._header[0] = 4
        got = ring.pop()
        assert got[:, 0].tolist() == [0.0, 1.0, 2.0]
        assert len(ring.pop()) == 0
        ring._data[3] = 3.0
        ring._seq[3] = 4
        assert ring.pop().tolist() == [[3.0, 3.0, 3.0]]
    finally:
        ring.close()


@settings(max_examples=100, deadline=None)
@given(batches=st.lists(st.integers(0, 12), min_size=1, max_size=20))
def test_rows_come_out_once_in_order_across_wraps(batches):
    ring = TelemetryRing.create(8, 2)
    try:
        sent, got = 0, []
        for n in batches:
            for _ in range(n):
                if ring.push(np.array([sent, -sent], dtype=float)):
                    sent += 1
            got += ring.pop()[:, 0].tolist()
        assert got == list(map(float, range(sent)))
    finally:
        ring.close()
