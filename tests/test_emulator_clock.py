"""The emulated robot's clock against the wall clock: the lag histogram, the meter and its
shared block, the stall fault, and a physics process that really falls behind."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mobets.firmware_mock.clock import (
    FINAL,
    LAG,
    PEAK,
    ROBOT_TIME,
    WATCH,
    WATCHED_FROM,
    ClockBlock,
    LagHistogram,
    LagMeter,
)
from mobets.firmware_mock.faults import FaultSpecError, parse_fault
from mobets.firmware_mock.physics_process import PhysicsProcess, PhysicsSpec
from mobets.core.plant import Plant
from mobets.firmware_mock.realtime import REALTIME_FRAME_S
from mobets.firmware_mock.truth import TruthFile, raw_path, read_truth

from mobets.emulator_watch import lag_over_control

lags = st.lists(st.floats(0.0, 0.5, allow_nan=False), min_size=1, max_size=300)


@settings(max_examples=200, deadline=None)
@given(values=lags, q=st.sampled_from([50.0, 90.0, 99.0, 100.0]))
def test_a_percentile_is_an_upper_bound_within_a_bin(values, q):
    h = LagHistogram()
    for v in values:
        h.add(v)
    exact = float(np.percentile(values, q, method="inverted_cdf"))
    got = h.percentile(q)
    assert h.max == max(values) and h.n == len(values)
    assert exact <= got <= max(values)
    # a bin is 10^(1/120) wide, ~1.9 %: the bound is never further off than that (or 1 µs)
    assert got <= max(exact * 10 ** (1 / LagHistogram.PER_DECADE), LagHistogram.LOW_S) + 1e-15


def test_an_empty_histogram_has_no_percentile():
    assert math.isnan(LagHistogram().percentile(50))


@pytest.fixture
def block():
    b = ClockBlock.create()
    yield b
    b.close()


def test_the_meter_counts_only_the_watched_frames(block):
    origin = 100.0
    meter = LagMeter(block, origin)
    meter.frame(origin + 0.001 + 0.030, 0.001)  # start-up: 30 ms late, not watched
    block[WATCH] = 1.0
    for k in range(2, 12):
        meter.frame(origin + k * 0.001 + 0.0002, k * 0.001)  # 0.2 ms late
    assert block[PEAK] == pytest.approx(0.0002) and block[WATCHED_FROM] == pytest.approx(0.002)
    assert block[LAG] == pytest.approx(0.0002) and block[ROBOT_TIME] == pytest.approx(0.011)
    block[WATCH] = 2.0  # the host's watch is over: a stall while it winds down does not count
    meter.frame(origin + 0.012 + 0.5, 0.012)
    meter.finish()
    figures = block.figures()
    assert block[FINAL] == 1.0 and figures["frames"] == 10
    assert figures["max"] == pytest.approx(0.2) and figures["p50"] == pytest.approx(0.2, rel=0.02)
    assert figures["before_control_max"] == pytest.approx(30.0)


def test_a_foreign_reader_sees_the_slots_and_leaves_the_block_to_its_owner(block):
    reader = ClockBlock.attach(block.name, foreign=False)
    block[PEAK] = 0.004
    assert reader[PEAK] == 0.004
    reader[WATCH] = 1.0
    assert block[WATCH] == 1.0
    reader.close()  # not the owner: the block lives on
    assert block.figures() is None  # and no figures before the physics has stopped


@pytest.mark.parametrize("spec, message", [
    ("stall:at=1", "stall needs ms=N"),
    ("stall:at=1,ms=0", "stall needs ms=N"),
    ("stall:at=x,ms=5", "take numbers"),
])
def test_a_bad_stall_says_what_it_takes(spec, message):
    with pytest.raises(FaultSpecError, match=message):
        parse_fault(spec)


def test_a_stall_is_a_physics_fault():
    f = parse_fault("stall:at=2,ms=50")
    assert (f.kind, f.start, f.ms) == ("stall", 2.0, 50.0)


def test_a_stalled_physics_falls_behind_by_the_stall_and_says_so(cfg, scenario, tmp_path):
    """The physics process itself stops for 40 ms (the `stall` fault): the frames after it
    are published ~40 ms late, the meter sees it, and the truth's CSV still gets every frame."""
    path = tmp_path / "truth.csv"
    TruthFile(path).close()
    plant = Plant.at_start(cfg, scenario)
    physics = PhysicsProcess(PhysicsSpec(cfg, scenario, plant.y.copy(), REALTIME_FRAME_S, path)).start()
    try:
        physics.clock[WATCH] = 1.0
        physics.stall(0.05, 0.04)
        deadline = time.monotonic() + 30
        while physics.clock[ROBOT_TIME] < 0.3 and time.monotonic() < deadline:
            time.sleep(0.01)
        peak = physics.clock[PEAK]
    finally:
        physics.stop()
    lag = physics.lag
    assert 0.035 <= peak <= 1.0, peak
    assert lag["max"] == pytest.approx(1e3 * peak) and lag["p50"] < 5.0  # one stall, not a slow physics
    assert lag["frames"] >= 250
    truth = read_truth(path)
    assert not raw_path(path).exists()  # the raw rows became CSV rows
    assert len(truth["t"]) >= lag["frames"]
    np.testing.assert_allclose(np.diff(truth["t"]), REALTIME_FRAME_S, atol=1e-9)


def test_a_killed_emulator_takes_its_physics_with_it():
    """SIGKILL leaves nobody to stop the physics: it must go by itself, or it holds a core
    and the emulator's stdout and stderr (whoever waits for their end waits for ever)."""
    import os
    import signal

    from emulator_session import read_ports_line, spawn

    proc = spawn("--print-ports")
    try:
        pid = read_ports_line(proc)["physics_pid"]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and _alive(pid):
            time.sleep(0.05)
        assert not _alive(pid)
        proc.communicate(timeout=10)  # both pipes reach their end
    finally:
        if proc.poll() is None:
            proc.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"  # a zombie is gone, bar its reaping
    except FileNotFoundError:
        return False


def test_the_lag_reported_is_the_lag_while_the_loop_controlled():
    """A stall during the emulator's stop (after the last tick) is not the run's lag; one
    inside the control window is, exactly, frame by frame. (The verdict is on what the
    devices sampled: tests/test_sample_age.py.)"""
    origin = 100.0
    t = np.arange(0.0, 3.0, 0.001)
    lag = np.full_like(t, 0.0002)
    lag[(t > 1.0) & (t < 1.004)] = 0.003  # a 3 ms stall while the loop controls
    lag[t > 2.5] = 0.012  # 12 ms while the emulator stops
    truth = {"t": np.r_[0.0, t], "mono": np.r_[origin, origin + t + lag]}
    physics = {"p50": 0.2, "p99": 12.0, "max": 12.0, "frames": t.size, "origin_mono": origin}

    got = lag_over_control(physics, truth, first_mono=origin + 0.5, last_mono=origin + 2.0)
    assert got["max"] == pytest.approx(3.0) and got["p50"] == pytest.approx(0.2)
    assert abs(got["frames"] - 1500) <= 1  # the 1.5 s window at 1 kHz
    assert lag_over_control(physics, None, origin, origin + 2.0) is physics  # no truth: the physics' own
