"""The loop's timing pieces without a real clock: Schedule on an injected clock and sleep,
LoopStats' summaries and bounds, and what realtime.enter_realtime asks of the OS.

The fake clock advances by `spin_step` at every look, so that a spin on it ends, and a
sleep moves it by exactly what was asked (plus an optional oversleep). Everything is
deterministic: no wall-clock time is measured or asserted.
"""

from __future__ import annotations

import errno
import gc
import os
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobets.loop import realtime
from mobets.loop.schedule import Schedule
from mobets.loop.stats import SECTIONS, LoopStats


class FakeTime:
    def __init__(self, t: float = 1000.0, spin_step: float = 1e-6, oversleep: float = 0.0):
        self.t = t
        self.spin_step = spin_step
        self.oversleep = oversleep
        self.sleeps: list[tuple[float, float]] = []  # (clock when asked, seconds asked)
        self.looks = 0

    def clock(self) -> float:
        self.looks += 1
        self.t += self.spin_step
        return self.t

    def sleep(self, seconds: float) -> None:
        assert seconds > 0, "Schedule must not ask for a sleep of zero or less"
        self.sleeps.append((self.t, seconds))
        self.t += seconds + self.oversleep

    def work(self, seconds: float) -> None:
        self.t += seconds


def make(period=0.002, spin=0.0002, **kw) -> tuple[Schedule, FakeTime]:
    ft = FakeTime(**kw)
    return Schedule(period, spin, clock=ft.clock, sleep=ft.sleep, start=ft.t), ft


# -- deadlines --------------------------------------------------------------------------------

def test_deadlines_are_on_the_grid_t0_plus_k_T_without_drift():
    period, spin = 0.002, 0.0002
    s, ft = make(period, spin)
    t0 = s.t0
    rng = random.Random(1)
    wakes = []
    for k in range(20_000):
        lateness = s.wait()
        wakes.append(ft.t)
        assert s.tick == k + 1
        assert 0.0 <= lateness < 3 * ft.spin_step
        # Work of a varying length, always shorter than the period: a re-anchoring timer
        # would add each tick's work or lateness to the next deadline and drift.
        ft.work(rng.uniform(0.0, 0.9 * period))
    wakes = np.array(wakes)
    grid = t0 + np.arange(len(wakes)) * period
    # Every wake-up is at its own deadline to within the spin's step, at tick 20 000 as at tick 1.
    assert np.all(wakes >= grid)
    assert np.max(wakes - grid) < 3 * ft.spin_step
    assert abs(wakes[-1] - (t0 + 19_999 * period)) < 3 * ft.spin_step
    assert s.missed == 0
    assert s.deadline(19_999) == pytest.approx(t0 + 19_999 * period, abs=1e-12)
    assert s.deadline() == pytest.approx(t0 + 20_000 * period, abs=1e-12)


def test_sleeps_until_spin_before_the_deadline_then_spins_to_it():
    period, spin = 0.010, 0.001
    s, ft = make(period, spin, spin_step=1e-6)
    s.wait()  # tick 0: its deadline is t0, now
    ft.work(0.003)
    looks_before = ft.looks
    lateness = s.wait()
    asked_at, asked = ft.sleeps[-1]
    # The sleep ends spin_s before the deadline ...
    assert asked_at + asked == pytest.approx(s.deadline(1) - spin, abs=2e-6)
    # ... and the rest is spun, one clock look per step, up to the deadline.
    spun = ft.looks - looks_before
    assert spun == pytest.approx(spin / ft.spin_step, rel=0.01)
    assert ft.t >= s.deadline(1)
    assert lateness == pytest.approx(ft.t - s.deadline(1), abs=1e-9)
    assert 0.0 <= lateness < 3 * ft.spin_step


def test_no_sleep_is_asked_for_within_spin_of_the_deadline():
    period, spin = 0.010, 0.001
    s, ft = make(period, spin)
    s.wait()
    ft.work(period - spin / 2)  # already inside the spin window
    n = len(ft.sleeps)
    s.wait()
    assert len(ft.sleeps) == n  # no sleep, only the spin
    assert ft.t >= s.deadline(1)


def test_an_oversleep_shorter_than_the_spin_is_absorbed_and_a_longer_one_is_lateness():
    period, spin = 0.010, 0.001
    s, ft = make(period, spin, oversleep=0.0004)
    s.wait()
    ft.work(0.002)
    assert s.wait() < 3 * ft.spin_step  # woke 0.6 ms early: the spin takes it to the deadline
    s2, ft2 = make(period, spin, oversleep=0.0015)
    s2.wait()
    ft2.work(0.002)
    lateness = s2.wait()
    assert lateness == pytest.approx(0.0015 - spin, abs=1e-5)  # woke 0.5 ms late
    assert s2.missed == 0


def test_an_overrun_of_more_than_a_period_skips_whole_periods_and_keeps_the_grid():
    period = 1.0
    s, ft = make(period, 0.01, spin_step=1e-6)
    t0 = s.t0
    s.wait()  # tick 0 at t0
    ft.work(3.5)  # tick 0 ran until t0 + 3.5: deadlines 1 and 2 have passed, 3 too (by 0.5)
    n_sleeps = len(ft.sleeps)
    lateness = s.wait()
    assert len(ft.sleeps) == n_sleeps  # late: it runs at once
    assert s.missed == 2  # deadlines t0 + 1 and t0 + 2 were skipped
    assert s.tick == 4  # the tick that ran was deadline 3
    assert lateness == pytest.approx(0.5, abs=1e-4)
    # The next deadline is on the original grid, not 1 s after the late tick.
    assert s.deadline() == pytest.approx(t0 + 4 * period, abs=1e-12)
    s.wait()
    assert ft.t == pytest.approx(t0 + 4 * period, abs=1e-4)
    assert s.missed == 2


def test_late_by_less_than_a_period_skips_nothing():
    s, ft = make(1.0, 0.01)
    s.wait()
    ft.work(1.6)  # deadline 1 passed by 0.6
    lateness = s.wait()
    assert s.missed == 0 and s.tick == 2
    assert lateness == pytest.approx(0.6, abs=1e-4)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=5.0), min_size=1, max_size=60),
       st.floats(min_value=0.0, max_value=0.3))
def test_any_sequence_of_work_keeps_lateness_nonnegative_and_accounts_for_every_period(works, oversleep):
    period, spin = 1.0, 0.1
    s, ft = make(period, spin, spin_step=1e-4, oversleep=oversleep)
    t0 = s.t0
    ran = []
    for w in works:
        lateness = s.wait()
        k = s.tick - 1
        ran.append(k)
        assert lateness >= 0.0
        assert lateness < period + 1e-3  # after skipping, it runs at the latest deadline passed
        assert ft.t >= t0 + k * period - 1e-9  # never before its deadline
        ft.work(w * period)
    # Ticks run in order; every deadline up to the last one either ran or was missed.
    assert ran == sorted(set(ran))
    assert len(ran) + s.missed == ran[-1] + 1


def test_period_must_be_positive():
    with pytest.raises(ValueError):
        Schedule(0.0)
    with pytest.raises(ValueError):
        Schedule(-0.002)


def test_start_defaults_to_the_clock_now():
    ft = FakeTime(t=5.0)
    s = Schedule(0.5, clock=ft.clock, sleep=ft.sleep)
    assert s.t0 == pytest.approx(5.0, abs=1e-5)


# -- LoopStats --------------------------------------------------------------------------------

def test_stats_summary_is_p50_p99_max_in_microseconds():
    st_ = LoopStats(200)
    for i in range(1, 101):
        # lateness 1..100 us; the sections 1x, 2x, 3x, 4x of it
        x = i * 1e-6
        st_.record(x, x, 2 * x, 3 * x, 4 * x)
    s = st_.summary()
    assert st_.n == 100
    lat = s["lateness_us"]
    assert lat["p50"] == pytest.approx(50.5)
    assert lat["p99"] == pytest.approx(np.percentile(np.arange(1, 101), 99))
    assert lat["max"] == pytest.approx(100.0)
    assert set(s["sections_us"]) == set(SECTIONS) == {"read", "compute", "write", "publish"}
    for j, name in enumerate(SECTIONS):
        assert s["sections_us"][name]["max"] == pytest.approx(100.0 * (j + 1))
        assert s["sections_us"][name]["p50"] == pytest.approx(50.5 * (j + 1))
    assert all(isinstance(v, float) for v in lat.values())


def test_stats_never_record_past_their_capacity():
    st_ = LoopStats(10)
    for i in range(25):
        st_.record(float(i), 0.0, 0.0, 0.0, 0.0)
    assert st_.n == 10
    assert st_.summary()["lateness_us"]["max"] == pytest.approx(9e6)  # samples 0..9 kept, the rest ignored
    assert st_.lateness.shape == (10,) and st_.sections.shape == (10, 4)


def test_the_delays_are_the_median_ages_in_lockstep_terms():
    """The servos' samples 1.5 to 2.5 ms old when the torque acts, the boards' 0.3 ms
    more (one outlier each way): lock-step's 0, 2.0, 0.3."""
    st_ = LoopStats(100)
    for arm in (1.5e-3, 2.0e-3, 2.5e-3, 2.0e-3, 9.0e-3):
        st_.record_ages(arm, arm + 0.3e-3)
    d = st_.summary()["delays_ms"]
    assert d == pytest.approx({"read": 0.0, "write": 2.0, "wheels": 0.3})
    assert st_.summary()["sample_to_torque_us"]["arm"]["max"] == pytest.approx(9000.0)


def test_stats_summary_of_nothing_is_null():
    assert LoopStats(5).summary()["delays_ms"] is None
    s = LoopStats(5).summary()
    assert s["lateness_us"] == {"p50": None, "p99": None, "max": None}
    assert all(v == {"p50": None, "p99": None, "max": None} for v in s["sections_us"].values())
    assert LoopStats(0).summary()["lateness_us"]["max"] is None


# -- realtime ---------------------------------------------------------------------------------

@pytest.fixture()
def os_state():
    """Whatever enter_realtime changes, put back: policy, priority, affinity, gc."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    affinity = os.sched_getaffinity(0)
    was_enabled = gc.isenabled()
    yield
    realtime.leave_realtime()
    os.sched_setscheduler(0, policy, param)
    os.sched_setaffinity(0, affinity)
    (gc.enable if was_enabled else gc.disable)()


def test_enter_realtime_for_real_returns_notes_and_leave_restores_gc(os_state):
    gc.enable()
    notes = realtime.enter_realtime(fifo=True)
    assert isinstance(notes, list) and all(isinstance(n, str) and "\n" not in n for n in notes)
    fifo_granted = os.sched_getscheduler(0) == os.SCHED_FIFO
    # Granted (root, CAP_SYS_NICE) or refused, the notes say which.
    assert fifo_granted == (not any("SCHED_FIFO" in n for n in notes))
    if fifo_granted:
        assert os.sched_getparam(0).sched_priority == realtime.FIFO_PRIORITY
    assert not gc.isenabled()
    assert gc.get_freeze_count() > 0
    realtime.leave_realtime()
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_refused_fifo_and_affinity_are_one_line_notes_each(os_state, monkeypatch):
    calls = []

    def refuse_fifo(pid, policy, param):
        calls.append(policy)
        raise PermissionError(errno.EPERM, "Operation not permitted")

    def refuse_affinity(pid, cpus):
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(os, "sched_setscheduler", refuse_fifo)
    monkeypatch.setattr(os, "sched_setaffinity", refuse_affinity)
    gc.enable()
    notes = realtime.enter_realtime(cpu=0, fifo=True)
    assert calls == [os.SCHED_FIFO]
    assert len(notes) == 2
    fifo, cpu = notes
    assert "SCHED_FIFO not permitted" in fifo and "Operation not permitted" in fifo
    assert "CPU affinity to core 0 not permitted" in cpu
    assert all("\n" not in n for n in notes)
    # A refusal stops nothing: the gc is still frozen and off for the hot path.
    assert not gc.isenabled() and gc.get_freeze_count() > 0
    realtime.leave_realtime()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_fifo_false_asks_for_nothing(os_state, monkeypatch):
    def forbidden(*a):
        raise AssertionError("sched_setscheduler called with fifo=False")

    monkeypatch.setattr(os, "sched_setscheduler", forbidden)
    assert realtime.enter_realtime(fifo=False) == []
    assert not gc.isenabled()
    realtime.leave_realtime()
    assert gc.isenabled()


def test_a_core_that_does_not_exist_is_a_note_not_an_error(os_state):
    notes = realtime.enter_realtime(cpu=4096, fifo=False)
    assert len(notes) == 1 and "core 4096" in notes[0]
    assert os.sched_getaffinity(0)  # still runnable somewhere
