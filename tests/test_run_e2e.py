"""`mobets run` end to end, as a user runs it: the console script in its own process, the
emulator behind two ptys, the loop in a process of its own, signals from outside.

The runs whose outcome cannot depend on the host's speed (lock-step, `mobets simulate`,
the silent-servo fault in lock-step) are started together once for the module and
checked by several tests; the real-time runs then go one at a time, so that they do not
compete with each other for two cores, and one that the host's timing stopped safely is
run again (see TIMING_TROUBLE). No timing value is asserted: the VM stalls.
"""

from __future__ import annotations

import json
import re
import select
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mobets.drivers.wheels import BusSettings, WheelBoards
from mobets.drivers.wheels.can_io import open_can_bus
from mobets.drivers.wheels.frames import PROTOCOL_VERSION, Fault

from mobets.core.config import load_config
from mobets.timeseries import read_csv
from run_rig import (
    ATTEMPTS,
    MOBETS,
    MOTORS,
    _start,
    _run,
    _rrd_ticks,
    _metrics,
    _assert_no_traceback,
    _retrying,
    _realtime_run,
    _interrupt_mid_run,
)

CONTROLLERS = ("nftsm", "eso-nftsm")
RATE = 250.0
LOCKSTEP = ("--duration", "1.5", "--rate", "250")
PARALLEL = 4  # lock-step and simulate runs at once (2 cores; each lock-step run is 3 processes)

# Tolerances of `run --emulate --lockstep` against `simulate` on the same scenario (1.5 s at
# 250 Hz). Measured (this machine): ee_rms_mm +0.021 % (nftsm) and +0.016 % (eso-nftsm);
# convergence_time_s equal (0.196 s, 0.188 s); ee_rms_mm_after_convergence +1.3 % and
# +4.7 %; torque RMS per joint within 3 %. The two differ only where the emulator is
# hardware: the torque reaches the plant through the servos' Goal Current register (3.36 mA
# units, ~4.9 mN m per unit at the joint) and the wheel boards' integer mA setpoints
# (0.75 mN m at the wheel), and the emulated MX-64 adds its torque-speed line (back EMF),
# which `simulate` does not model. The sensors have the resolution of simulate's
# SensorModel, and their registers (counts, 0.229 rpm units, counts per velocity window)
# convert back to the same values: the first measurement, and so the first torque, are
# equal. From tick 1 the true states differ by micro-radians; the first measurement one
# count apart comes about tick 9, and from there the reaching law (k4 = 215, boundary layer
# 0.005) turns single counts into different torque sequences with the same statistics. So
# the transient metrics agree closely, and the small after-convergence RMS (0.2-0.4 mm, a
# few counts' worth) least; the margins below are 100x, 2 periods and 5x what was measured.
EE_RMS_REL = 0.02
CONVERGENCE_PERIODS = 2
AFTER_CONVERGENCE_REL = 0.25


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("run_e2e")


@pytest.fixture(scope="module")
def batch(work):
    """name -> (returncode, stdout, stderr, out dir) of every host-speed-independent run."""
    specs = {}
    for c in CONTROLLERS:
        specs[f"simulate-{c}"] = ["simulate", *LOCKSTEP, "--controller", c]
        specs[f"lockstep-{c}"] = ["run", "--emulate", "--lockstep", *LOCKSTEP, "--controller", c]
    specs["lockstep-eso-nftsm-again"] = ["run", "--emulate", "--lockstep", *LOCKSTEP, "--controller", "eso-nftsm"]
    specs["silent"] = ["run", "--emulate", "--lockstep", *LOCKSTEP, "--fault", "silent:id=2,from=0.5"]
    results, pending, running = {}, list(specs.items()), {}
    deadline = time.monotonic() + 400
    try:
        while pending or running:
            while pending and len(running) < PARALLEL:
                name, args = pending.pop(0)
                out = work / name
                running[name] = (_start([*args, "--out", out], cwd=work), out)
            for name, (proc, out) in list(running.items()):
                if proc.poll() is not None:
                    stdout, stderr = proc.communicate()
                    del running[name]
                    results[name] = (proc.returncode, stdout, stderr, out)
            assert time.monotonic() < deadline, f"still running: {sorted(running)}"
            time.sleep(0.1)
    finally:
        for proc, _ in running.values():
            proc.kill()
            proc.wait()
    return results


# -- lock-step against the in-process simulation ----------------------------------------------

@pytest.mark.parametrize("controller", CONTROLLERS)
def test_lockstep_run_reproduces_simulate(batch, controller):
    rc, _, err, out = batch[f"simulate-{controller}"]
    assert rc == 0, err
    sim = _metrics(out)
    rc, stdout, err, out = batch[f"lockstep-{controller}"]
    assert rc == 0, err
    _assert_no_traceback(err)
    run = _metrics(out)
    assert run["mode"] == "emulate" and run["lockstep"] is True and run["controller"] == controller
    assert run["exit"] == "completed", run["exit_reason"]
    assert run["tracking_source"] == "emulator ground truth"
    n = int(1.5 * RATE) + 1
    assert run["loop"]["ticks"] == n and run["loop"]["missed"] == 0 and run["loop"]["telemetry_dropped"] == 0
    assert run["emulator"]["torque_on_at_exit"] == []

    s, r = sim["tracking"], run["tracking"]
    assert r["ee_rms_mm"] == pytest.approx(s["ee_rms_mm"], rel=EE_RMS_REL)
    assert s["convergence_time_s"] is not None and r["convergence_time_s"] is not None
    assert abs(r["convergence_time_s"] - s["convergence_time_s"]) <= CONVERGENCE_PERIODS / RATE + 1e-9
    assert r["ee_rms_mm_after_convergence"] == pytest.approx(s["ee_rms_mm_after_convergence"],
                                                             rel=AFTER_CONVERGENCE_REL)

    # Tick for tick: the same times and the same path, and the true state starts equal.
    ts_sim, ts_run = read_csv(batch[f"simulate-{controller}"][3] / "timeseries.csv"), read_csv(out / "timeseries.csv")
    assert ts_sim.rows == ts_run.rows == n
    np.testing.assert_allclose(ts_run.time, np.arange(n) / RATE, atol=1e-9)
    np.testing.assert_allclose(ts_run["P_d"], ts_sim["P_d"], atol=1e-12)
    # theta_d is corrected from each run's own odometry (loop/pose_feedback.py), which the
    # devices' units (a Goal Current in mA) make differ by micro-radians
    np.testing.assert_allclose(ts_run["theta_d"], ts_sim["theta_d"], atol=1e-4)
    np.testing.assert_allclose(ts_run["theta"][0], ts_sim["theta"][0], atol=1e-8)
    np.testing.assert_allclose(ts_run["tau"][0], ts_sim["tau"][0], atol=1e-6)  # the same first measurement
    if controller == "eso-nftsm":
        assert np.isfinite(ts_run["f"][:-1]).all()  # the emulator's true disturbance, from its truth file

    # Both left a Rerun recording: every tick live (the loop's own health among it), the
    # emulator's truth added after the run.
    for m, d in ((sim, batch[f"simulate-{controller}"][3]), (run, out)):
        assert m["telemetry"]["rows_sent"] == n and m["telemetry"]["dropped_rows"] == 0
        assert m["telemetry"]["rrd"] == str(d / "run.rrd")
    ticks = _rrd_ticks(out / "run.rrd")
    for entity in ("plots/theta_d/1", "plots/loop/lateness_s", "plots/tau/3", "truth/plots/P_e/X", "plots/f/2"):
        assert ticks.get(entity) == n, (entity, ticks.get(entity))
    assert "plots/loop/lateness_s" not in _rrd_ticks(batch[f"simulate-{controller}"][3] / "run.rrd")


def test_set_overrides_reach_the_emulated_robot(work):
    """--set changes the robot on both sides of the wire: here where the emulated robot
    starts, which only the emulator knows (its truth), against the file's offset."""
    out = work / "set-offset"
    r = _run(["run", "--emulate", "--lockstep", "--duration", "0.1", "--rate", "250",
              "--set", "initial_offset.theta_rad=[0.1, -0.1, 0.02, -0.02, 0.02]", "--out", out], cwd=work)
    assert r.returncode == 0, r.stderr
    ts = read_csv(out / "timeseries.csv")
    np.testing.assert_allclose(ts["theta"][0] - ts["theta_d"][0], [0.1, -0.1, 0.02, -0.02, 0.02], atol=1e-9)


def test_lockstep_runs_are_repeatable(batch):
    (rc1, _, e1, out1), (rc2, _, e2, out2) = batch["lockstep-eso-nftsm"], batch["lockstep-eso-nftsm-again"]
    assert rc1 == rc2 == 0, (e1, e2)
    m1, m2 = _metrics(out1), _metrics(out2)
    assert m1["tracking"] == m2["tracking"]
    assert m1["control"] == m2["control"]
    assert m1["eso"] == m2["eso"]
    # and not only the summaries: every tick of the timeseries
    t1, t2 = read_csv(out1 / "timeseries.csv"), read_csv(out2 / "timeseries.csv")
    for name in ("theta", "theta_meas", "tau", "x3_hat", "f", "P_e"):
        np.testing.assert_array_equal(t1[name], t2[name], err_msg=name)


# -- a servo going silent mid-run -------------------------------------------------------------

def test_a_servo_going_silent_ends_in_a_safe_stop_with_the_others_off(batch):
    rc, stdout, err, out = batch["silent"]
    assert rc == 3, err
    _assert_no_traceback(err)
    m = _metrics(out)
    assert m["exit"] == "safe_stop"
    assert "servo(s) 2 did not answer" in m["exit_reason"]
    assert "\n" not in m["exit_reason"]
    assert f"mobets: safe stop: {m['exit_reason']}" in err.splitlines()
    # What ran is written: the ticks up to the fault, and a little after.
    ts = read_csv(out / "timeseries.csv")
    assert ts.rows == m["loop"]["ticks"] > 0.5 * RATE
    assert 0.5 <= ts.time[-1] < 1.0
    assert m["bus"]["timeouts"] > 0
    # From the emulator's side: every motor on the bus heard the torque-off ...
    status = json.loads((out / "emulator_status.json").read_text())
    assert set(status["torque_on"]) == MOTORS
    on = set(m["emulator"]["torque_on_at_exit"])
    assert on.isdisjoint({"servo_1", "servo_3", "wheel_1", "wheel_2"})
    # ... and the unplugged servo 2 could not: it still has torque enabled, and the run
    # says so, in metrics.json and on the terminal, rather than claiming all motors off.
    assert on == {"servo_2"} and status["torque_on"]["servo_2"] is True
    (error,) = m["loop"]["deactivate_errors"]
    assert "servo(s) 2" in error and "torque is off on servo(s) 1, 3" in error
    assert any(line.startswith("mobets: warning: switching the motors off: ") and "servo(s) 2" in line
               for line in err.splitlines()), err


def test_wheel_replies_too_late_for_the_cycle_stop_the_loop_not_the_activation(batch, work):
    # Every wheel reply 20 ms late: no cycle's wait (1.8 ms at 500 Hz) can see one, whatever
    # the host does. Activation has no deadline: it waits for the first state. The cycle's
    # reads then fail one after another, and the budget ends the run with the reason.
    out = work / "late-wheels"

    def attempt():
        r = _run(["run", "--emulate", "--duration", "1", "--fault", "delay:bus=can,ms=20", "--out", out], cwd=work)
        return r, (r.returncode if r.returncode != 3 else 0), r.stderr  # exit 3 is what is expected here

    r = _retrying(attempt, out)
    rc, err = r.returncode, r.stderr
    assert rc == 3, err
    _assert_no_traceback(err)
    m = _metrics(out)
    assert m["exit"] == "safe_stop"
    assert not m["exit_reason"].startswith("no valid state at activation"), m["exit_reason"]
    assert "right wheel board did not answer; left wheel board did not answer" in m["exit_reason"]
    assert m["loop"]["ticks"] > 0
    assert (out / "timeseries.csv").exists()
    assert m["emulator"]["torque_on_at_exit"] == []


# -- real time --------------------------------------------------------------------------------

def _check_summary(x: dict) -> None:
    assert set(x) == {"p50", "p99", "max"}
    assert all(isinstance(v, float) and v >= 0 for v in x.values()), x


def test_realtime_run_reports_the_loop_and_the_bus(batch, work):
    out = work / "realtime"
    r = _realtime_run(["run", "--emulate", "--duration", "1"], out, cwd=work)
    assert r.returncode == 0, r.stderr
    _assert_no_traceback(r.stderr)
    m = _metrics(out)
    assert m["mode"] == "emulate" and m["lockstep"] is False and m["rate_hz"] == load_config().loop.rate_hz
    assert m["exit"] == "completed", m["exit_reason"]
    loop = m["loop"]
    assert isinstance(loop["ticks"], int) and loop["ticks"] > 0
    assert isinstance(loop["missed"], int) and loop["missed"] >= 0
    _check_summary(loop["lateness_us"])
    assert set(loop["sections_us"]) == {"read", "compute", "write", "publish"}
    for section in loop["sections_us"].values():
        _check_summary(section)
    assert isinstance(loop["cpu_percent"], float) and loop["cpu_percent"] >= 0
    assert isinstance(loop["telemetry_dropped"], int) and loop["telemetry_dropped"] >= 0
    bus = m["bus"]
    for key in ("transactions", "retries", "timeouts", "crc_errors"):
        assert isinstance(bus[key], int) and bus[key] >= 0, (key, bus)
    assert bus["transactions"] > loop["ticks"]  # at least one group read per tick, and the set-up
    ts = read_csv(out / "timeseries.csv")
    assert ts.rows + loop["telemetry_dropped"] == loop["ticks"]
    assert np.all(np.diff(ts.time) > 0)  # missed periods are skipped, never run twice
    assert m["emulator"]["torque_on_at_exit"] == []
    assert m["tracking_source"] == "emulator ground truth"
    lag = m["emulator"]["realtime_lag_ms"]  # the robot kept the wall clock, and says how well
    # what its devices answered with was never older than the bound (the run completed), and
    # the physics' own lag per frame is reported beside it (a stalled VM can push that past
    # the bound while no device looks)
    assert 0 < lag["sample_age_max"] <= m["emulator"]["max_lag_ms"] == 5.0
    # the host's watch alone judged: its emulator ran none of a standalone emulator's own
    assert "lag_bound_passed" not in json.loads((out / "emulator_status.json").read_text())
    assert isinstance(lag["samples_caught_up"], int) and lag["samples_caught_up"] >= 0
    assert 0 < lag["p50"] <= lag["p99"] <= lag["max"]
    assert lag["frames"] >= 900  # every millisecond of control: 1 s and the approach
    cpu = m["cpu_percent_by_process"]
    assert set(cpu) == {"loop", "emulator", "wheels", "physics", "parent"}
    assert all(isinstance(v, float) and 0 < v < 200 for v in cpu.values()), cpu


def test_an_emulator_that_falls_behind_the_wall_clock_ends_the_run_with_its_own_exit(work):
    """The physics stops for 80 ms half a second into control (a starved emulator, on
    purpose): the run stops at once with exit 5, one line that gives the lag and what to
    do, every motor off, and its files written. The bound is raised to 20 ms so that only
    the stall passes it: a CI run on this loaded 2-core VM once passed the default 5 ms of
    its own before the stall came."""
    out = work / "stalled"

    def attempt():  # a safe stop before the stall (CI once missed 14 deadlines at the start) is run again
        r = _run(["run", "--emulate", "--duration", "3", "--fault", "stall:at=0.5,ms=80", "--set",
                  "emulator.max_lag_ms=20", "--out", out], cwd=work)
        return r, r.returncode, r.stderr

    r = _retrying(attempt, out, lag_expected=True)
    assert r.returncode == 5, r.stderr
    _assert_no_traceback(r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.startswith("mobets: emulator lag:")]
    assert len(lines) == 1, r.stderr
    assert re.search(r"fell \d+\.\d ms behind the wall clock at t = ", lines[0])
    assert "--rate" in lines[0] and "--lockstep" in lines[0]
    m = _metrics(out)
    assert m["exit"] == "emulator_lag" and m["exit_reason"] == lines[0].removeprefix("mobets: emulator lag: ")
    assert m["emulator"]["torque_on_at_exit"] == []
    # a device answered from the stalled frame, older than the bound, and the run stopped
    # then, within the 80 ms stall (whose late frames the physics publishes after the
    # loop's last tick, outside the window its per-frame lag is reported over)
    assert 20.0 < m["emulator"]["realtime_lag_ms"]["sample_age_max"] < 100.0
    assert m["emulator"]["max_lag_ms"] == 20.0
    ts = read_csv(out / "timeseries.csv")
    # fault time counts from the first control cycle (the approach to the start included):
    # the run stopped soon after the stall, not at its end
    assert 0.4 < ts.time[-1] - ts.time[0] < 1.5


@pytest.mark.parametrize("sig, to_group, mode", [
    (signal.SIGINT, False, "realtime"),
    (signal.SIGTERM, False, "realtime"),
    (signal.SIGINT, True, "lockstep"),
], ids=["SIGINT-realtime", "SIGTERM-realtime", "ctrl-c-to-the-group-lockstep"])
def test_a_signal_mid_run_is_an_interrupted_exit_with_every_motor_off(batch, work, sig, to_group, mode):
    out = work / f"signal-{sig}-{to_group}-{mode}"
    # 250 Hz: the rate is not what this is about, and real time leaves the emulator more room
    args = ["run", "--emulate", "--duration", "20", "--rate", "250"] + (["--lockstep"] if mode == "lockstep" else [])

    def attempt():
        res = _interrupt_mid_run(args, out, work, sig, to_group)
        return res, res[1], res[3]  # a timing stop before the signal, or between it and the exit

    signalled, rc, screen, stderr = _retrying(attempt, out) if mode == "realtime" else attempt()[0]
    assert signalled, (rc, stderr)
    assert rc == 130, (rc, stderr)
    _assert_no_traceback(stderr)
    m = _metrics(out)
    assert m["exit"] == "interrupted"
    assert m["exit_reason"].startswith("interrupted at t = ")
    ts = read_csv(out / "timeseries.csv")
    assert 0 < ts.rows == m["loop"]["ticks"] - m["loop"]["telemetry_dropped"]
    assert ts.time[-1] < 20.0  # it stopped early
    assert "end-effector RMS error" in screen or "loop:" in screen
    # From the emulator's side, after the loop let go: no motor has torque.
    assert m["emulator"]["torque_on_at_exit"] == []
    status = json.loads((out / "emulator_status.json").read_text())
    assert set(status["torque_on"]) == MOTORS
    assert not any(status["torque_on"].values()), status


# -- a robot on --port: a standalone emulator -------------------------------------------------

def _leave_watchdog_latched(can_port: str) -> None:
    bus = open_can_bus("slcan", can_port, 1_000_000, sleep_after_open=0)
    try:
        boards = WheelBoards(bus, load_config().actuators.wheel, BusSettings(watchdog_s=0.02))
        boards.configure(timeout=5.0)
        boards.enable()
        boards.poll(0.3)  # no setpoints: each board's watchdog trips and latches
        assert all(f & Fault.WATCHDOG for f in boards.faults.values()) and len(boards.faults) == 2, boards.faults
    finally:
        bus.shutdown()


STANDALONE_RATE = 125


def _run_on_a_fresh_standalone_emulator(work, out, status_file, ports_seen: list):
    """One attempt: a fresh emulator (a retried run would find the boards' latched
    WATCHDOG), its boards left latched as by a session that died, a 2 s run on its ports;
    ((run, emulator's exit code, its stderr), returncode, stderr)."""
    emu = subprocess.Popen([str(MOBETS), "emulate", "--print-ports", "--status", str(status_file)], cwd=work,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        ready, _, _ = select.select([emu.stdout], [], [], 60)
        assert ready, "the emulator printed no ports"
        ports = json.loads(emu.stdout.readline())
        ports_seen[:] = [ports]
        # 125 Hz: the rate is not what this test is about. At 250 Hz on a 2-core machine
        # the loop, its parent, the emulator's servers and its physics share the cores
        # (once: 9 % of the ticks missed, the arm 37 mrad off in the last 0.5 s). Not 100 Hz
        # either: below ~125 Hz the shipped gains chatter even in lock-step (100 Hz: the
        # arm 3.7-6.2 mrad RMS there, and in CI's real time 20-69 mrad, twice; 125 Hz:
        # 0.6-1.6, 250 Hz: 0.3-0.6).
        _leave_watchdog_latched(ports["can"])
        r = _run(["run", "--port", ports["dynamixel"], "--can", f"slcan:{ports['can']}", "--duration", "2",
                  "--rate", str(STANDALONE_RATE), "--out", out], cwd=work)
    finally:
        emu.send_signal(signal.SIGINT)
        try:
            _, emu_err = emu.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            emu.kill()
            _, emu_err = emu.communicate()
    return (r, emu.returncode, emu_err), r.returncode, r.stderr


def _off_real_time(out, status_file) -> str | None:
    """Why a run that completed on a machine that stalled is no measure of tracking: the
    emulator says when it fell behind its bound while the host controlled, the loop how many
    deadlines it missed."""
    status, loop = json.loads(status_file.read_text()), _metrics(out)["loop"]
    missed = loop["missed"] / max(1, loop["ticks"])
    if status.get("lag_bound_passed"):
        return f"was no real-time test: the emulator fell {status['lag_over_control_max_ms']:.1f} ms behind"
    if missed > 0.05:
        return f"was no real-time test: the loop missed {100 * missed:.0f} % of its ticks"
    # A host stalled between its reads and its writes (once: 3.6 % of the deadlines missed,
    # but the state 15 ms old at p99 when its torque acted, at 125 Hz) controls on samples
    # older than a period, which no law here is built for yet (docs/results.md).
    worst = max(loop["sample_to_torque_us"][bus]["p99"] for bus in ("arm", "wheels")) / 1e3
    return f"was no real-time test: sample to torque {worst:.1f} ms at p99" if worst > 1e3 / STANDALONE_RATE else None


def _assert_what_configure_found(m: dict, stderr: str, port: str) -> None:
    """Said at the start and kept in the metrics."""
    robot = m["robot"]
    assert (robot["port"], robot["baud"], robot["protocol"]) == (port, 1_000_000, 2)
    assert [(s["id"], s["joint"], s["model_number"]) for s in robot["servos"]] == [(1, 1, 311), (2, 2, 311), (3, 3, 311)]
    assert [(b["side"], b["node"], b["protocol_version"]) for b in robot["wheel_boards"]] == \
        [("right", 1, PROTOCOL_VERSION), ("left", 2, PROTOCOL_VERSION)]
    assert f"mobets: robot: servos 1, 2, 3 (MX-64(2.0) firmware 44) at 1000000 bps on {robot['port']}" in stderr


def _assert_the_sensors_say_it_tracked(ts) -> None:
    """The arm's measured joints on theta_d over the last 0.5 s of 2 (converged by ~0.35 s;
    2-3 mrad RMS; a loaded machine converges later, and a 1 s run's last 0.3 s caught it
    still converging), the wheels within 0.1 rad."""
    late = ts.time >= ts.time[-1] - 0.5
    error = np.abs(ts["theta_meas"][late] - ts["theta_d"][late])
    rms = np.sqrt(np.mean(error**2, axis=0))
    print("last 0.5 s: RMS", rms, "max", error.max(axis=0))
    # RMS, not the largest: on a machine that stalls, one late cycle is a spike (CI saw
    # 58 mrad for a tick with the RMS of the rest a few mrad); the largest only bounds it.
    # 20 mrad, not 10: nine runs on 2026-12-21 measured 1.2-5.5 mrad on the arm, two others
    # 10.4 and 12.2 on one joint (one in CI), their wheels off by 15-18 mrad too (against
    # 3-9): the whole run disturbed, as this VM's stalls do; a law that lost the path is off
    # by the 40 mm start's tens of mrad and more.
    assert rms[2:].max() < 0.02, rms
    assert error[:, 2:].max() < 0.1, error[:, 2:].max(axis=0)
    assert error[:, :2].max() < 0.1, error[:, :2].max(axis=0)


def test_run_on_ports_of_a_standalone_emulator(batch, work):
    out, status_file = work / "robot", work / "standalone_status.json"
    ports_seen: list[dict] = []
    r, emu_rc, emu_err = _retrying(lambda: _run_on_a_fresh_standalone_emulator(work, out, status_file, ports_seen),
                                   out, lambda result: _off_real_time(out, status_file))
    if r.returncode == 0 and (why := _off_real_time(out, status_file)) is not None:
        # Tracking on a machine that never kept real time measures the machine (CI, once:
        # three runs 12.8-13.1 ms behind, the third's arm 50 mrad off): as test_latency does.
        pytest.skip(f"this machine did not keep real time in {ATTEMPTS} runs (the last {why})")
    assert r.returncode == 0, r.stderr
    _assert_no_traceback(r.stderr)
    assert "cleared the watchdog fault latched when the last session stopped" in r.stderr
    m = _metrics(out)
    assert m["mode"] == "robot" and m["exit"] == "completed"
    assert m["scenario"] == "the robot"
    # No ground truth on a robot: tracking is what the sensors and odometry say.
    assert m["tracking_source"] == "measured (sensors and odometry)"
    assert m["tracking"]["ee_rms_mm"] is not None and m["tracking"]["ee_rms_mm"] >= 0
    assert "emulator" not in m
    _assert_what_configure_found(m, r.stderr, ports_seen[0]["dynamixel"])
    _assert_the_sensors_say_it_tracked(read_csv(out / "timeseries.csv"))
    # The emulator saw every motor switched off when the run ended.
    assert emu_rc == 130, emu_err  # stopped by its SIGINT
    assert "torque on: none" in emu_err
    status = json.loads(status_file.read_text())
    assert set(status["torque_on"]) == MOTORS and not any(status["torque_on"].values())
    # and it watched its own lag over the run's control (from its first cycle to torque off)
    assert status["lag_over_control_max_ms"] is not None and status["max_lag_ms"] == 5.0
    assert status["physics_lag_over_control_max_ms"] is not None
