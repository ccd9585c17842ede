"""ControlLoop over an honest in-process Hardware (tests/loop_helpers.PlantHardware: the
true robot's plant behind the sensors' quantization, as `mobets simulate` couples them).

Lock-step: the loop reproduces Simulation.run, its rows carry the reference's times, and
a failed read holds the last good state and says so. Every way out (the end, a budget of
failed reads, a stale state, Ctrl-C, an exception anywhere) deactivates the hardware once
and leaves every motor off; deactivation's own errors are reported, not raised.
"""

from __future__ import annotations

import multiprocessing
import signal

import numpy as np
import pytest
from loop_helpers import PlantHardware, SpyController

from mobets.core.control.law import make_controller
from mobets.loop.control_loop import ControlLoop, FaultBudget
from mobets.loop.pose_feedback import pose_feedback
from mobets.loop.rows import WIDTH, columns
from mobets.core.model.dynamics import ReducedDynamics
from mobets.simulate import Simulation
from mobets.telemetry.ring import TelemetryRing

RATE = 250.0
DT = 1.0 / RATE


@pytest.fixture(autouse=True)
def keep_signal_handlers():
    """ControlLoop ignores SIGINT/SIGTERM while it shuts down (its process exits after);
    the test process must get its own handlers back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


class Rig:
    def __init__(self, cfg, scenario, robot, reference, n, controller="eso-nftsm", *, rate=RATE, lockstep=True,
                 budget=FaultBudget(), **hw):
        self.n, self.rate = n, rate
        self.hw = PlantHardware(cfg, scenario, **hw)
        self.ctl = SpyController(make_controller(controller, cfg, ReducedDynamics(robot)))
        # The reference as the loop's process samples it (the conftest's is built once; its
        # samples do not depend on the horizon it was built for).
        self.reference = reference.sample(np.arange(n) / rate)
        self.ring = TelemetryRing.create(n + 8, WIDTH)
        # with the configuration's pose feedback, as the loop's process builds it
        self.loop = ControlLoop(self.hw, self.ctl, self.reference, robot, self.ring, rate, lockstep=lockstep,
                                budget=budget, pose_feedback=pose_feedback(cfg, robot))

    def run(self):
        self.result = self.loop.run()
        self.rows = self.ring.pop()
        return self.result

    def close(self):
        self.ring.close()

    def assert_shut_down(self):
        """Whatever happened: deactivated exactly once, every motor off."""
        assert self.hw.calls["deactivate"] == 1
        assert not self.hw.any_torque_on, self.hw.torque_on
        assert "\n" not in self.result.exit_reason


@pytest.fixture()
def rig(cfg, scenario, robot, reference):
    made = []

    def make(n, **kw):
        r = Rig(cfg, scenario, robot, reference, n, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


# -- a run that completes ---------------------------------------------------------------------

@pytest.mark.parametrize("controller", ["nftsm", "eso-nftsm"])
def test_lockstep_run_completes_and_reproduces_the_in_process_simulation(cfg, scenario, reference, rig, controller):
    n = 200
    r = rig(n, controller=controller)
    res = r.run()
    assert res.exit == "completed", res.exit_reason
    assert res.ticks == n and res.missed == 0
    assert res.deactivate_errors == []
    r.assert_shut_down()
    assert r.hw.calls["read"] == n and r.hw.calls["write"] == n
    # reads and writes alternate, one pair per tick, at the reference's times
    assert [c for c, _ in r.hw.log] == ["read", "write"] * n
    c = columns(r.rows)
    assert len(r.rows) == n
    np.testing.assert_allclose(c["t"][:, 0], r.reference.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["t"][:, 0], np.arange(n) * DT, rtol=0, atol=1e-12)
    assert np.all(c["fresh"][:, 0] == 1.0) and r.ctl.fresh == [True] * n
    assert np.all(c["lateness"] == 0.0)  # lock-step waits for no deadline
    # theta_d is the reference, corrected from the odometry pose (loop/pose_feedback.py);
    # without a pose error that correction stays within the quantization's millirad
    np.testing.assert_allclose(c["theta_d"], r.reference.theta, rtol=0, atol=2e-3)

    # The same plant, sensors and controller in one process: Simulation.run. The loop's
    # sequence per tick (read = quantize, step, write = hold tau over dt) is Simulation's,
    # so the two must agree to rounding.
    sim = Simulation(cfg, scenario, controller, (n - 1) / RATE, RATE, reference=reference).run().timeseries
    assert sim.rows == n
    np.testing.assert_allclose(c["theta_meas"], sim["theta_meas"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["tau"], sim["tau"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(c["theta_d"], sim["theta_d"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(r.hw.true_theta), sim["theta"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["e1"], sim["e1"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["pose_d"], sim["pose_d"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["P_d"], sim["P_d"], rtol=0, atol=1e-12)
    if controller == "eso-nftsm":
        np.testing.assert_allclose(c["x3_hat"], sim["x3_hat"], rtol=0, atol=1e-7)
    else:
        assert np.isnan(c["x3_hat"]).all()


def test_in_lockstep_every_torque_is_held_its_period(rig):
    """The plant steps a period per setpoint, however long the host took: each row's hold is 1."""
    r = rig(50)
    r.hw.slow_reads = {10: 2.5 * DT}
    assert r.run().exit == "completed"
    np.testing.assert_array_equal(columns(r.rows)["hold"][:, 0], 1.0)


def test_odometry_in_the_rows_follows_the_wheels(cfg, scenario, rig, robot):
    """The loop's odometry against what it did not compute: the plant's own platform pose
    (integrated by its dynamics, the rolling constraint inside the pinocchio model), and
    the heading in closed form, r / 2l times the wheels' turned difference, which no
    integration scheme may drift from."""
    r = rig(50)
    r.run()
    c = columns(r.rows)
    theta = c["theta_meas"]
    true_pose = np.array(r.hw.true_pose)
    assert abs(true_pose[0, 2] - r.reference.pose[0][2]) > 0.05  # the scenario's wheel offsets turned it
    # each wheel read to one encoder count: the pose to a few times that over the wheel radius
    count = 2 * np.pi / (cfg.actuators.wheel.encoder_counts_per_motor_rev * cfg.actuators.wheel.gear_ratio)
    np.testing.assert_allclose(c["pose_odom"][:, :2], true_pose[:, :2], rtol=0, atol=5 * count * robot.wheel_radius)
    k = robot.wheel_radius / (2 * robot.half_track)
    turned = (theta[:, 0] - theta[0, 0]) - (theta[:, 1] - theta[0, 1])
    np.testing.assert_allclose(c["pose_odom"][:, 2] - c["pose_odom"][0, 2], k * turned, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c["pose_odom"][:, 2], true_pose[:, 2], rtol=0, atol=5 * count * k)
    assert np.ptp(true_pose[:, 0]) > 10 * count * robot.wheel_radius  # the platform did move


# -- failed reads -----------------------------------------------------------------------------

def test_a_failed_read_holds_the_last_good_state_and_tells_the_controller(rig):
    n = 60
    r = rig(n)
    r.hw.fail_reads_from, r.hw.fail_reads_count = 20, 2  # ticks 20 and 21
    res = r.run()
    assert res.exit == "completed", res.exit_reason
    r.assert_shut_down()
    c = columns(r.rows)
    fresh = c["fresh"][:, 0]
    assert fresh[20] == 0.0 and fresh[21] == 0.0
    assert np.all(np.delete(fresh, [20, 21]) == 1.0)
    # held: the rows show the state read at tick 19, not the failed reads' NaN
    for k in (20, 21):
        np.testing.assert_array_equal(c["theta_meas"][k], c["theta_meas"][19])
        np.testing.assert_array_equal(c["theta_dot_meas"][k], c["theta_dot_meas"][19])
        np.testing.assert_array_equal(r.ctl.theta[k], r.ctl.theta[19])
    assert np.all(np.isfinite(c["theta_meas"])) and np.all(np.isfinite(c["tau"]))
    assert r.ctl.fresh[20] is False and r.ctl.fresh[21] is False
    assert r.ctl.fresh.count(False) == 2
    # and a fresh read afterwards is used again: the plant moved on meanwhile
    assert not np.array_equal(c["theta_meas"][22], c["theta_meas"][19])


def test_n_consecutive_failed_reads_end_in_a_safe_stop_naming_them(rig):
    n = 80
    r = rig(n, budget=FaultBudget(max_consecutive_failures=3, max_stale_s=10.0))
    r.hw.fail_reads_from, r.hw.fail_reads_count = 30, 1000
    res = r.run()
    assert res.exit == "safe_stop"
    assert "3 consecutive failed reads" in res.exit_reason
    assert "servo(s) 2 did not answer" in res.exit_reason
    assert f"t = {32 * DT:.3f} s" in res.exit_reason
    r.assert_shut_down()
    # ticks 30 and 31 held and went on; the third failure stopped before tick 32's write
    assert r.hw.calls["read"] == 33 and r.hw.calls["write"] == 32
    assert len(r.rows) == 32 and res.ticks == 32
    assert r.ctl.fresh[30:] == [False, False]


def test_two_failures_then_a_good_read_reset_the_count(rig):
    """Budget 3 in a row: failures at reads 10, 11, 13 and 14 (four, but never three in a
    row) complete; 10, 11 and 12 stop."""
    r = rig(60, budget=FaultBudget(max_consecutive_failures=3, max_stale_s=10.0))
    r.hw.fail_reads_at = {10, 11, 13, 14}
    res = r.run()
    assert res.exit == "completed", res.exit_reason
    assert r.ctl.fresh.count(False) == 4
    r.assert_shut_down()
    r = rig(60, budget=FaultBudget(max_consecutive_failures=3, max_stale_s=10.0))
    r.hw.fail_reads_at = {10, 11, 12}
    assert r.run().exit == "safe_stop"
    r.assert_shut_down()


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_too_long_without_a_good_read_ends_in_a_safe_stop(rig, lockstep):
    # Each failing read takes 5 ms (a timeout's worth); the budget allows 100 in a row but
    # only 20 ms without a good state.
    r = rig(200, lockstep=lockstep, budget=FaultBudget(max_consecutive_failures=100, max_stale_s=0.02))
    r.hw.fail_reads_from, r.hw.fail_reads_count, r.hw.fail_sleep_s = 40, 1000, 0.005
    res = r.run()
    assert res.exit == "safe_stop"
    assert res.exit_reason.startswith("no good read for "), res.exit_reason
    assert "ms at t = " in res.exit_reason and "servo(s) 2 did not answer" in res.exit_reason
    ms = float(res.exit_reason.split("no good read for ")[1].split(" ms")[0])
    assert ms >= 20.0  # past the budget: the figure is rounded to a tenth of a ms (20.04 reads 20.0)
    assert "hung or starved host" not in res.exit_reason  # the loop kept reading: the devices went quiet
    r.assert_shut_down()
    assert 0 < r.hw.calls["read"] - 40 < 100  # it did not wait for the consecutive budget


def test_a_silence_across_the_loops_own_stall_names_the_host(rig):
    """One failing read that itself took 120 ms (the host stopped or starved inside it): the
    state is stale past the 50 ms budget, and the loop, not the devices, went away."""
    r = rig(100, lockstep=False, budget=FaultBudget(max_consecutive_failures=100, max_stale_s=0.05))
    r.hw.fail_reads_from, r.hw.fail_reads_count, r.hw.fail_sleep_s = 40, 1, 0.12
    res = r.run()
    assert res.exit == "safe_stop"
    assert res.exit_reason.startswith("no good read for "), res.exit_reason
    gap = float(res.exit_reason.split("the loop itself went ")[1].split(" ms")[0])
    assert 120 <= gap < 1000, res.exit_reason
    assert res.exit_reason.endswith("between two reads (a hung or starved host)"), res.exit_reason
    assert r.hw.calls["read"] == 41
    r.assert_shut_down()


def test_each_row_says_how_many_periods_were_skipped_before_it(rig):
    """Real time: reads that overrun by whole periods make the schedule skip them, and the
    rows carry each skip, so the live view and the parent's warnings can show them."""
    r = rig(150, lockstep=False)
    r.hw.slow_reads = {30: 3.5 * DT, 80: 2.5 * DT}
    res = r.run()
    assert res.exit == "completed", res.exit_reason
    c = columns(r.rows)
    skipped = c["skipped"][:, 0]
    ticks = np.rint(c["t"][:, 0] * RATE).astype(int)
    # the rows' own times agree: a row that follows a gap says how wide the gap was
    np.testing.assert_array_equal(skipped[1:], np.diff(ticks) - 1)
    assert skipped[0] >= 0  # a late first tick says what it skipped too
    # Periods skipped after the last tick (its overrun ran past the end) are in no row.
    # A read n.5 periods long ends past n deadlines: n - 1 of them are skipped whole and the
    # n-th tick runs late, so at least 2 after the first slow read and 1 after the second.
    assert 3 <= skipped.sum() <= res.missed
    assert skipped[31] >= 2  # the row after the 3.5-period read
    # and how long the torque before it was in force: the slow read's own tick held the one
    # before it over its period and the read (4.5 periods, 3.5), the skipping tick after it less
    hold = c["hold"][:, 0]
    assert np.isnan(hold[0])
    assert hold[30] >= 4.0 and hold[80] >= 3.0, (hold[30], hold[80])


def test_a_stop_request_ends_the_run_at_the_next_tick_with_every_motor_off(rig):
    """The parent sets a shared value (the emulator fell behind the wall clock): the loop
    stops before its next read, through deactivate, and says when."""
    r = rig(100)
    stop = multiprocessing.get_context("spawn").RawValue("i", 0)
    r.loop.stop_request = stop
    write = r.hw.write

    def write_then_request(t, dt, tau):
        write(t, dt, tau)
        if r.hw.calls["write"] == 30:
            stop.value = 1

    r.hw.write = write_then_request
    res = r.run()
    assert res.exit == "stopped" and res.exit_reason == f"stopped on request at t = {30 * DT:.3f} s"
    assert res.ticks == 30 and r.hw.calls["read"] == 30
    r.assert_shut_down()


def test_activation_without_a_valid_state_is_a_safe_stop(rig):
    r = rig(20)
    hw = r.hw

    def bad_activate():
        hw.calls["activate"] += 1
        for k in hw.torque_on:
            hw.torque_on[k] = True
        m = hw.m
        m.ok, m.error = False, "right wheel board did not answer"
        return m

    hw.activate = bad_activate
    res = r.run()
    assert res.exit == "safe_stop"
    assert res.exit_reason == "no valid state at activation: right wheel board did not answer"
    assert hw.calls["read"] == 0 and hw.calls["write"] == 0
    r.assert_shut_down()


# -- interruptions and exceptions ---------------------------------------------------------------

def test_keyboard_interrupt_from_read_mid_run_is_an_interrupted_exit(rig):
    r = rig(100)
    r.hw.raise_on_read[37] = KeyboardInterrupt()
    res = r.run()
    assert res.exit == "interrupted"
    assert res.exit_reason == f"interrupted at t = {37 * DT:.3f} s"
    assert len(r.rows) == 37 and res.ticks == 37
    r.assert_shut_down()
    assert r.hw.calls["write"] == 37


@pytest.mark.parametrize("where", ["read", "write", "activate"])
def test_any_exception_from_the_hardware_is_a_safe_stop_with_the_motors_off(rig, where):
    r = rig(100)
    boom = OSError(5, "Input/output error")
    if where == "read":
        r.hw.raise_on_read[12] = boom
    elif where == "write":
        r.hw.raise_on_write[12] = boom
    else:
        r.hw.raise_on_activate = boom
    res = r.run()
    assert res.exit == "safe_stop"
    assert res.exit_reason == "OSError: [Errno 5] Input/output error"
    r.assert_shut_down()


def test_a_bug_in_the_controller_is_a_safe_stop_too(rig):
    r = rig(50)
    inner = r.ctl.step

    def step(*a, **kw):
        if len(r.ctl.fresh) == 10:
            raise ZeroDivisionError("float division by zero")
        return inner(*a, **kw)

    r.ctl.step = step
    res = r.run()
    assert res.exit == "safe_stop" and res.exit_reason == "ZeroDivisionError: float division by zero"
    r.assert_shut_down()


def test_deactivate_failures_are_collected_in_the_result(rig):
    r = rig(30)
    r.hw.deactivate_refuses = ("servo_3", "wheel_L")
    res = r.run()
    assert res.exit == "completed"
    assert res.deactivate_errors == ["wheel_L: torque off not confirmed", "servo_3: torque off not confirmed"]
    r.assert_shut_down()


@pytest.mark.parametrize("first", ["completed", "interrupted", "safe_stop"])
def test_deactivate_raising_is_collected_not_raised(rig, first):
    r = rig(30)
    r.hw.deactivate_raises = RuntimeError("CAN bus went away")
    if first == "interrupted":
        r.hw.raise_on_read[5] = KeyboardInterrupt()
    elif first == "safe_stop":
        r.hw.raise_on_write[5] = OSError(5, "Input/output error")
    res = r.run()  # must return, not raise
    assert res.exit == first
    assert any("CAN bus went away" in e for e in res.deactivate_errors), res.deactivate_errors
    r.assert_shut_down()


def test_in_lockstep_the_stale_budget_counts_the_loops_own_time(rig):
    # Failing reads that take no wall time at all: only the loop's periods can make the
    # state stale. 22 ms at 250 Hz: the 6th failure in a row (24 ms) stops, the 5th (20 ms) not.
    r = rig(100, budget=FaultBudget(max_consecutive_failures=100, max_stale_s=0.022))
    r.hw.fail_reads_from, r.hw.fail_reads_count = 40, 1000
    res = r.run()
    assert res.exit == "safe_stop"
    assert res.exit_reason == f"no good read for 24.0 ms at t = {45 * DT:.3f} s: servo(s) 2 did not answer"
    assert r.hw.calls["read"] == 46 and len(r.rows) == 45
    r.assert_shut_down()


def test_in_lockstep_slow_good_reads_do_not_count_as_stale(rig):
    # Every read takes 30 ms of wall time (a slow emulator), and one fails: the budget of
    # 20 ms is of the loop's time, 4 ms here, so the run goes on.
    r = rig(30, budget=FaultBudget(max_consecutive_failures=5, max_stale_s=0.02))
    inner = r.hw.read

    def slow_read(t, dt):
        import time
        time.sleep(0.03)
        return inner(t, dt)

    r.hw.read = slow_read
    r.hw.fail_reads_from, r.hw.fail_reads_count = 10, 1
    res = r.run()
    assert res.exit == "completed", res.exit_reason
    assert r.ctl.fresh.count(False) == 1


def test_an_interrupt_during_the_approach_reports_the_ticks_own_time(cfg, scenario, robot, reference):
    # The robot starts 0.6 rad away on joint 2: the loop drives there first, on ticks with
    # negative times, before the trajectory's t = 0.
    n = 50
    hw = PlantHardware(cfg, scenario)
    hw.plant.y[3] += 0.6
    ring = TelemetryRing.create(4096, WIDTH)
    try:
        loop = ControlLoop(hw, make_controller("eso-nftsm", cfg, ReducedDynamics(robot)),
                           reference.sample(np.arange(n) / RATE), robot, ring, RATE, lockstep=True)
        hw.raise_on_read[37] = KeyboardInterrupt()
        res = loop.run()
        rows = ring.pop()
    finally:
        ring.close()
    assert res.exit == "interrupted"
    t37 = float(loop.ref.t[37])
    assert t37 < 0  # still approaching
    assert res.exit_reason == f"interrupted at t = {t37:.3f} s"
    np.testing.assert_allclose(columns(rows)["t"][:, 0], loop.ref.t[:37])
    assert hw.calls["deactivate"] == 1 and not hw.any_torque_on


def test_the_loops_process_takes_the_first_signal_and_quietly_ignores_the_next(monkeypatch):
    # A Ctrl-C at a terminal reaches the loop's process and the parent, which forwards a
    # SIGTERM: the second must not land in the shutdown (it once cut deactivate() short
    # and left motors on), nor be reported on stderr as "ignored due to race condition".
    import os
    import sys
    import threading
    import time

    from mobets.signals import interrupt_once

    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: unraisable.append(repr(u.exc_value)))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, interrupt_once)
    both = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, both)
    try:
        # Both on their way before Python handles either; sent to this thread, as a
        # process-wide kill would be taken by any other thread that does not block them
        # (the Rerun SDK's, after a test that recorded a run).
        me = threading.get_ident()
        signal.pthread_kill(me, signal.SIGINT)
        signal.pthread_kill(me, signal.SIGTERM)
        with pytest.raises(KeyboardInterrupt):
            signal.pthread_sigmask(signal.SIG_UNBLOCK, both)
            time.sleep(5)  # the first handler runs here, and raises
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, both)
    time.sleep(0.05)  # the second is handled here: nothing happens
    os.kill(os.getpid(), signal.SIGTERM)  # and any later one
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.05)
    assert unraisable == []
