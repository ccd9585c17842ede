"""A board's latch time on the host's clock (drivers/wheels/board_clock.py), from the
16-bit microseconds it reports, against boards with a known offset, delay and drift."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mobets.drivers.wheels.board_clock import WRAP_US, BoardClock


def _board_us(latch_s: float, offset_s: float, rate: float = 1.0) -> int:
    """What a board whose clock reads offset + rate * host time stamps a latch with."""
    return round((offset_s + rate * latch_s) * 1e6) % WRAP_US


def test_a_constant_delay_maps_each_latch_onto_its_stamp():
    clock, offset, delay = BoardClock(), 1234.5678, 0.4e-3
    for k in range(200):
        stamp = 10.0 + 0.004 * k
        assert clock.latch_time(_board_us(stamp + delay, offset), stamp) == pytest.approx(stamp, abs=1e-6)


def test_a_spread_delay_is_taken_out_but_for_the_least_of_it():
    """Stamps 0.1 to 1.1 ms before the latch, as this machine's: each latch lands at its
    true time less the least delay (the window's 500 cycles see one within a few us of
    it); the stamp alone was up to 1.1 ms off."""
    rng, clock, offset = np.random.default_rng(7), BoardClock(), 42.0
    delays = rng.uniform(0.1e-3, 1.1e-3, 1000)
    delays[0] = 0.1e-3  # the least, at the start
    errors = []
    for k, delay in enumerate(delays):
        stamp = 5.0 + 0.004 * k
        latch = stamp + delay
        errors.append(clock.latch_time(_board_us(latch, offset), stamp) - (latch - 0.1e-3))
    assert np.max(np.abs(errors)) <= 20e-6 and errors[0] == pytest.approx(0.0, abs=1e-6)
    assert np.max(delays) > 1.0e-3


def test_a_silence_longer_than_the_wrap_is_taken_whole():
    clock, offset, delay = BoardClock(), 7.0, 0.2e-3
    for stamp in (1.0, 1.004, 1.008, 2.5, 2.504, 30.0):  # 1.5 s and 27.5 s: many 65.5 ms wraps
        assert clock.latch_time(_board_us(stamp + delay, offset), stamp) == pytest.approx(stamp, abs=1e-6)


def test_a_drifting_board_clock_is_followed_within_the_window():
    """25 ppm fast over a minute at 250 Hz: the latch times stay within the drift of one
    window (50 us), not the minute's 1.5 ms."""
    clock, rate, worst = BoardClock(), 1 + 25e-6, 0.0
    for k in range(15000):
        stamp = 0.004 * k
        got = clock.latch_time(_board_us(stamp + 0.3e-3, 3.0, rate), stamp)
        worst = max(worst, abs(got - stamp))
    assert worst < 55e-6


@settings(max_examples=100, deadline=None)
@given(offset=st.floats(-1e4, 1e4), gaps=st.lists(st.floats(0.5e-3, 0.3), min_size=1, max_size=200),
       spread=st.lists(st.floats(0.0, 2e-3), min_size=1, max_size=200), least=st.floats(0.0, 1e-3))
def test_any_latch_lands_within_its_delay_past_the_least_of_the_window(offset, gaps, spread, least):
    """Whatever the offset, the gaps (wraps included) and the delays: a latch's host time
    is its true time less the least delay seen over the window up to it (to 2 us)."""
    clock, stamp, seen = BoardClock(), 100.0, []
    for k, gap in enumerate(gaps):
        stamp += gap
        delay = least + spread[k % len(spread)]
        seen.append((stamp, delay))
        got = clock.latch_time(_board_us(stamp + delay, offset), stamp)
        floor = min(d for s, d in seen if s >= stamp - BoardClock.WINDOW_S)
        assert got == pytest.approx(stamp + delay - floor, abs=2e-6)
        assert got >= stamp - 2e-6  # never before the SYNC left the host


def _boards_rig(cfg, host_now: list):
    import uuid

    import can

    from mobets.drivers.wheels import BusSettings, WheelBoards
    from mobets.firmware_mock.wheels import BoardConfig, BoardsOnBus, WheelBoard

    wheel, channel = cfg.actuators.wheel, f"clock-{uuid.uuid4()}"
    host_bus, board_bus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    bridge = BoardsOnBus(board_bus, [WheelBoard(BoardConfig.from_actuator(n, wheel)) for n in (1, 2)])
    client = WheelBoards(host_bus, wheel, BusSettings(), clock=lambda: host_now[0])

    def close():
        bridge.stop()
        host_bus.shutdown()
        board_bus.shutdown()

    return client, bridge, host_bus, close


BOARD_ORIGIN = 7.25  # the boards' own time base: any


def test_the_emulated_boards_latch_times_reach_the_host_through_their_frames(cfg):
    """Two emulated boards on python-can's virtual bus, the host's SYNCs reaching them
    0.1-0.9 ms after the host stamped them: each wheel's latched_at is when its board
    latched, on the host's clock, less the least delay."""
    host_now = [50.0]
    client, bridge, _, close = _boards_rig(cfg, host_now)
    try:
        for k, delay in enumerate([0.1e-3, 0.9e-3, 0.4e-3, 0.7e-3, 0.2e-3]):
            host_now[0] = 50.0 + 0.004 * k
            client.sync()
            bridge.poll(BOARD_ORIGIN + host_now[0] + delay)  # the boards handle it, and latch, then
            reading = client.read(0.5)
            for side in ("right", "left"):
                assert reading.states[side].latched_at == pytest.approx(host_now[0] + delay - 0.1e-3, abs=1.5e-6)
    finally:
        close()


def test_a_host_held_up_while_it_sends_a_sync_does_not_misplace_the_latches_after_it(cfg):
    """The host preempted for 3 ms as its SYNC's write returns, the frame already on its
    way (the board latches 0.2 ms after the stamp, as every cycle): a stamp taken after the
    write would be 2.8 ms past the latch, become the least delay, and place every latch of
    the filter's next 2 s 2.8 ms early. Taken before the write, nothing moves."""
    host_now = [50.0]
    client, bridge, host_bus, close = _boards_rig(cfg, host_now)
    send = host_bus.send

    def held_up(msg, timeout=None):
        send(msg, timeout)
        if msg.arbitration_id == 0x080 and stall[0]:
            host_now[0] += 3e-3

    stall = [False]
    host_bus.send = held_up
    try:
        for k in range(30):
            start = host_now[0] = 50.0 + 0.004 * k
            stall[0] = k == 10
            client.sync()
            bridge.poll(BOARD_ORIGIN + start + 0.2e-3)
            latched = client.read(0.5).states["right"].latched_at
            assert latched == pytest.approx(start, abs=1.5e-6), k
    finally:
        close()


def test_a_board_that_restarts_is_mapped_afresh_from_its_first_heartbeat(cfg):
    """Both boards restart and start their microsecond clocks from zero: to the host's
    unwrapping their latches now read 15.5 ms later than the old clock would have, and the
    least delay the filter holds would place them 15.5 ms late for 2 s. Their power-on
    heartbeats' uptime goes back, and the host learns their clocks anew."""
    from mobets.firmware_mock.wheels import BoardConfig, WheelBoard

    host_now, booted = [50.0], BOARD_ORIGIN + 50.0 + 0.2e-3  # the first poll boots them
    client, bridge, _, close = _boards_rig(cfg, host_now)
    try:
        for k in range(40):
            start = host_now[0] = 50.0 + 0.004 * k
            if k == 29:  # restarted 50 ms past a whole wrap of the old clock: 15.5 ms ahead of it
                bridge.boards = [WheelBoard(BoardConfig.from_actuator(n, cfg.actuators.wheel)) for n in (1, 2)]
                bridge.poll(booted + 0.065536 + 0.050)  # powered on: the heartbeat at uptime 0
                client.poll(0.2)
            client.sync()
            bridge.poll(BOARD_ORIGIN + start + 0.2e-3)
            reading = client.read(0.5)
            assert reading.states["right"].latched_at == pytest.approx(start, abs=1.5e-6), k
    finally:
        close()
