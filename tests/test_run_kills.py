"""The host killed or hung mid-run (`mobets run --port` on a standalone emulator, or
`--emulate`): from the emulator's ground truth, every motor stops, by the host where it
sees the end and by the devices' own watchdogs where it cannot; and the run's files
survive."""

from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from run_rig import (
    ATTEMPTS,
    _timing_trouble,
    _run,
    _metrics,
    _assert_no_traceback,
    _interrupt_mid_run,
    _children,
    _loop_process,
    _act_mid_run,
    _assert_stopped_within_the_watchdog,
    _standalone,
    _stop_standalone,
    _torques,
)
from mobets.timeseries import read_csv


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("run_kills")


def test_a_host_killed_with_sigkill_leaves_every_motor_stopped_by_the_devices_own_watchdogs(work):
    """`mobets run --port` on a standalone emulator, its whole process group SIGKILLed mid-run:
    nothing of the host can switch a motor off. From the emulator's ground truth, every
    motor's torque is zero within its device's watchdog (the servos' Bus Watchdog, 100 ms;
    the boards' own, 50 ms at 250 Hz) of the kill, where the servos were pulling before it."""
    truth = work / "killed_truth.csv"
    emu, ports = _standalone(work, truth)
    killed_at: list[float] = []
    try:
        args = ["run", "--port", ports["dynamixel"], "--can", f"slcan:{ports['can']}", "--duration", "20",
                "--rate", "250"]
        signalled, _, _, stderr = _interrupt_mid_run(args, work / "killed", work, signal.SIGKILL, True, killed_at)
        assert signalled, stderr
        time.sleep(0.5)  # the devices' watchdogs have their time
    finally:
        _stop_standalone(emu)
    _assert_stopped_within_the_watchdog(truth, killed_at[0])


# A servo trips 100 ms after the last instruction it heard, seen at its next 5 ms tick, and
# the physics takes the new torque at its next 1 ms frame; the emulator, on this loaded VM,
# hears the host's last bytes up to ~40 ms after they were written (measured: the last
# torque 54-125 ms after the kill).


def _kill_loop(proc) -> None:
    os.kill(_loop_process(proc), signal.SIGKILL)


def _kill_parent(proc) -> None:
    proc.send_signal(signal.SIGKILL)


@pytest.mark.parametrize("act", [_kill_loop, _kill_parent], ids=["loop-process", "parent"])
def test_either_process_of_the_host_killed_leaves_every_motor_stopped(work, act):
    """The loop's process SIGKILLed (the parent lives), or the parent SIGKILLed (the loop's
    process lives, and gets a SIGTERM from the kernel): within the servos' watchdog time,
    every motor's torque is zero in the emulator's ground truth."""
    truth = work / f"killed-{act.__name__}.csv"
    emu, ports = _standalone(work, truth)
    killed_at: list[float] = []

    def on_the_path(proc):  # the approach to the path's start first (4.7 s from where the emulator starts)
        time.sleep(6.0)
        killed_at.append(time.monotonic())
        act(proc)

    try:
        args = ["run", "--port", ports["dynamixel"], "--can", f"slcan:{ports['can']}", "--duration", "20",
                "--rate", "250"]
        signalled, _, _, stderr = _act_mid_run(args, work / f"killed-{act.__name__}", work, on_the_path)
        assert signalled, stderr
        time.sleep(0.5)
    finally:
        _stop_standalone(emu)
    mono, tau = _torques(truth)
    driving = np.abs(tau).max(axis=1) > 0
    print("the last torque", mono[driving][-1] - killed_at[0] if driving.any() else None, "s after the kill")
    _assert_stopped_within_the_watchdog(truth, killed_at[0])
    # What the run did up to the kill is on disk, and a report reads it as truncated.
    out = work / f"killed-{act.__name__}"
    r = _run(["report", out, "--out", work / f"report-{act.__name__}"], cwd=work)
    assert r.returncode == 0, r.stderr
    assert "truncated: the run's process ended at t = " in r.stderr, r.stderr


def test_a_host_hung_for_a_second_is_stopped_by_the_devices_and_stops_safely_when_it_wakes(work):
    """SIGSTOP to the whole host for 1 s, then SIGCONT: meanwhile the devices' watchdogs stop
    every motor; woken, the loop finds the boards' latched watchdog fault and stops safely."""
    truth = work / "hung.csv"
    emu, ports = _standalone(work, truth)
    stopped_at: list[float] = []

    def hang(proc):
        os.killpg(proc.pid, signal.SIGSTOP)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGCONT)

    out = work / "hung"
    try:
        args = ["run", "--port", ports["dynamixel"], "--can", f"slcan:{ports['can']}", "--duration", "20",
                "--rate", "250"]
        signalled, rc, _, stderr = _act_mid_run(args, out, work, hang, stopped_at)
        assert signalled, stderr
    finally:
        _stop_standalone(emu)
    assert rc == 3, stderr
    _assert_no_traceback(stderr)
    m = _metrics(out)
    # Woken, the loop's first read finds the boards' latched fault; or, if the boards'
    # frames have not reached it yet (a loaded machine's emulator), that its state is a second old
    # and it was the host that went away.
    reason = m["exit_reason"]
    assert m["exit"] == "safe_stop" and ("WATCHDOG" in reason or "(a hung or starved host)" in reason), reason
    if "WATCHDOG" not in reason:
        assert float(reason.split("the loop itself went ")[1].split(" ms")[0]) >= 1000, reason
    mono, tau = _torques(truth)
    hung = (mono > stopped_at[0] + 0.110) & (mono < stopped_at[0] + 0.9)
    assert hung.sum() > 100 and np.abs(tau[hung]).max() == 0.0, np.abs(tau[hung]).max(axis=0)


def test_the_emulator_killed_mid_run_is_a_safe_stop_with_the_run_written(work):
    """`mobets run --emulate` whose emulator is SIGKILLed mid-run (the robot gone at once):
    the loop's reads fail, it stops safely (exit 3) and names why; timeseries and metrics
    are written. (No device is left to switch off, or to ask.)"""
    out = work / "emulator-killed"

    def kill_emulator(proc):
        (pid,) = [pid for pid, cmd in _children(proc.pid) if " emulate " in cmd]
        os.kill(pid, signal.SIGKILL)

    args = ["run", "--emulate", "--duration", "20", "--rate", "250"]

    for _ in range(ATTEMPTS):  # a run the host's timing stopped before the kill (emulator lag) runs again
        shutil.rmtree(out, ignore_errors=True)
        signalled, rc, _, stderr = _act_mid_run(args, out, work, kill_emulator)
        if signalled or not _timing_trouble(rc, stderr):
            break
        print(f"stopped on the host's timing before the kill: {stderr.strip().splitlines()[-1]}; run again")
    assert signalled, stderr
    assert rc == 3, (rc, stderr)
    _assert_no_traceback(stderr)
    m = _metrics(out)
    assert m["exit"] == "safe_stop" and m["exit_code"] == 3, m["exit_reason"]
    assert read_csv(out / "timeseries.csv").rows > 0
    # and the run says why its links failed: the emulator had gone
    assert "mobets: error: the emulator had exited (code -9) before the run ended" in stderr, stderr
    assert m["emulator"]["ended_by_itself"]["exit_code"] == -9


# -- bad input --------------------------------------------------------------------------------


PARENT = """
import subprocess, sys, time
emulator = subprocess.Popen([sys.argv[1], "emulate", "--host-watches", "--print-ports", "--lockstep"],
                            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True, text=True)
print(emulator.pid, emulator.stdout.readline().strip(), flush=True)
time.sleep(120)
"""


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in f)  # a zombie has ended
    except FileNotFoundError:
        return True


def test_the_emulator_of_a_run_killed_with_sigkill_stops_serving(work):
    """`mobets run --emulate` starts its emulator in a session of its own (a terminal's
    Ctrl-C must reach the loop first), where it serves until told to stop: a run killed
    outright left it serving for ever. Its parent's death is a SIGTERM to it now."""
    import subprocess
    import sys

    from run_rig import MOBETS

    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(MOBETS)], stdout=subprocess.PIPE, text=True)
    emulator = None
    try:
        emulator = int(parent.stdout.readline().split()[0])  # printed once its ports are up
        parent.kill()
        parent.wait()
        give_up = time.monotonic() + 30.0
        while not _gone(emulator) and time.monotonic() < give_up:
            time.sleep(0.05)
        assert _gone(emulator), "the emulator served on after its run was killed"
    finally:
        if parent.poll() is None:
            parent.kill()
        if emulator is not None and not _gone(emulator):
            os.kill(emulator, signal.SIGKILL)
