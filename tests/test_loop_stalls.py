"""The loop on a host that stalls (tests/virtual_host.py): this VM's worst minutes, its vCPU
preempted for 1-3.8 ms at a time, reproduced exactly in virtual wall time, with the robot
moving on meanwhile. The control must come through them converged, as it does on a quiet
host; the law's one-step deadbeat, held over the periods the host skipped, did not
(loop.hold_aware = false)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.loop.rows import columns
from mobets.run.deadlines import hold_summary
from virtual_host import VirtualClock, preemptions, run_virtual

STALLS = (1.5, 4.5)  # s from the loop's start, inside a 6 s run converged by 0.2 s
SEED = 1


def _config(hold_aware: bool = True):
    cfg = load_config()
    return cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"hold_aware": hold_aware})})


def _stalled(cfg, controller: str):
    frozen = preemptions(*STALLS, np.random.default_rng(SEED))
    return run_virtual(cfg, load_scenario(scenario_path(cfg)), controller, frozen)


def _arm_chattering(run) -> float:
    return float(sum(run.metrics["control"]["chattering"][2:]))


def test_the_virtual_clock_resumes_a_frozen_host_where_its_stall_ends():
    clock = VirtualClock([(0.010, 0.013)])
    clock.run(0.009)
    assert clock.now - clock.origin == pytest.approx(0.009)
    clock.run(0.002)  # ends inside the stall: resumes at its end
    assert clock.now - clock.origin == pytest.approx(0.013)
    clock.run(0.001)
    assert clock.now - clock.origin == pytest.approx(0.014)


@pytest.fixture(scope="module")
def quiet():
    cfg = _config()
    return {c: run_virtual(cfg, load_scenario(scenario_path(cfg)), c, []) for c in ("eso-nftsm", "nftsm")}


@pytest.mark.parametrize("controller", ["eso-nftsm", "nftsm"])
def test_three_seconds_of_a_preempted_host_leave_the_control_converged(quiet, controller):
    regular, stalled = quiet[controller], _stalled(_config(), controller)
    assert regular.result.missed == 0 and stalled.result.exit == "completed"
    assert stalled.result.missed >= 50  # the stalls skipped deadlines, as this VM's did
    tracking = stalled.metrics["tracking"]
    # converged before the stalls and never over 1 mm through them
    assert tracking["converged"] and tracking["convergence_time_s"] < STALLS[0], tracking
    assert tracking["steady"]["max_mm"] < 1.0
    assert tracking["steady"]["rms_mm"] < 1.3 * regular.metrics["tracking"]["steady"]["rms_mm"]
    assert _arm_chattering(stalled) < 2 * _arm_chattering(regular)


def test_a_deadbeat_law_does_not_survive_the_same_stalls(quiet):
    """The rig reproduces what real-time runs here showed: with a horizon of one step, the
    torques of ticks before a skipped deadline act over two periods, overshoot e2 = 0, and
    the arm swings between its torque limits."""
    stalled = _stalled(_config(hold_aware=False), "eso-nftsm")
    tracking = stalled.metrics["tracking"]
    assert not tracking["converged"] or tracking["convergence_time_s"] > STALLS[0], tracking
    assert _arm_chattering(stalled) > 4 * _arm_chattering(quiet["eso-nftsm"])
    swing = np.abs(np.diff(columns(stalled.rows)["tau"][:, 2:], axis=0)).max(axis=0)
    limits = np.array(_config().joint_torque_limits[2:])
    assert (swing > 1.9 * limits).any(), swing  # from one limit to the other within a tick


SLOW_RATE = 125.0  # a period of 8 ms: the same stalls fall inside its ticks and skip none


@pytest.fixture(scope="module")
def quiet_slow():
    cfg = _config()
    return run_virtual(cfg, load_scenario(scenario_path(cfg)), "eso-nftsm", [], rate_hz=SLOW_RATE)


def _stalled_slow(cfg):
    frozen = preemptions(*STALLS, np.random.default_rng(SEED))
    return run_virtual(cfg, load_scenario(scenario_path(cfg)), "eso-nftsm", frozen, rate_hz=SLOW_RATE)


def test_stalls_inside_the_ticks_skip_no_deadline_and_leave_the_control_tracking(quiet_slow):
    """A host stalled between its read and its write holds the torque before up to 1.6
    periods without missing a deadline: the horizon follows the hold measured, not the
    deadlines skipped. Stretched for skipped deadlines alone (as it was), the window's error
    was 0.69 mm RMS, 3.1 times the quiet run's (2.18 mm at worst), and the arm chattered 3.2
    times as much; now 0.28 mm (0.82 at worst) and 1.14 times."""
    stalled = _stalled_slow(_config())
    assert stalled.result.exit == "completed" and stalled.result.missed == 0
    quiet_rms, _ = quiet_slow.ee_between(*STALLS)
    rms, worst = stalled.ee_between(*STALLS)
    assert rms < 1.8 * quiet_rms and worst < 1.0, (rms, worst, quiet_rms)
    assert _arm_chattering(stalled) < 1.5 * _arm_chattering(quiet_slow)


def test_without_the_hold_the_same_stalls_inside_the_ticks_throw_the_arm(quiet_slow):
    stalled = _stalled_slow(_config(hold_aware=False))
    assert stalled.result.missed == 0
    assert stalled.ee_between(*STALLS)[0] > 2 * quiet_slow.ee_between(*STALLS)[0]
    assert _arm_chattering(stalled) > 2 * _arm_chattering(quiet_slow)


def test_tuned_gains_come_through_the_stalls():
    """configs/tuned.toml trusts the integrated velocity for the position (count_weight
    0.057): stepped a period while its states were off the deadlines' grid, its filter
    integrated the rate over the wrong time and the stalls' 3 s tracked 0.72-0.92 mm RMS
    (1.6-2.2 max; 0.13 quiet). Stepped the time between the states' instants, 0.21-0.22."""
    cfg = load_config(Path(__file__).parents[1] / "configs" / "tuned.toml")
    stalled = run_virtual(cfg, load_scenario(scenario_path(cfg)), "eso-nftsm",
                          preemptions(*STALLS, np.random.default_rng(SEED)))
    rms, worst = stalled.ee_between(*STALLS)
    assert stalled.result.missed >= 50 and rms < 0.4 and worst < 1.0, (stalled.result.missed, rms, worst)


def test_the_rows_measure_the_holds_that_no_missed_deadline_shows(quiet_slow):
    """The same stalls at 125 Hz skip no deadline, so the deadlines' count says the host was
    healthy; each row's `hold` (the torque before it, write to write) shows the stalls: past
    1.5 periods within them, a period exactly on the quiet host and outside them."""
    stalled = _stalled_slow(_config())
    assert stalled.result.missed == 0
    for run in (quiet_slow, stalled):
        c = columns(run.rows)
        t, hold = c["t"][:, 0], c["hold"][:, 0]
        outside = (t < STALLS[0]) | (t > STALLS[1] + 1.0 / SLOW_RATE)
        np.testing.assert_allclose(hold[1:][outside[1:]], 1.0, atol=1e-3)
        assert np.isnan(hold[0])  # the first torque had none before it
        summary = hold_summary(t, hold)
        assert summary["max"] == np.nanmax(hold) and summary["long_over"] == 1.5
        if run is quiet_slow:
            assert summary["long"] == 0 and summary["max"] < 1.001
        else:
            long = t[hold > 1.5]
            assert summary["long"] == len(long) >= 3 and 1.6 < summary["max"] < 2.0, summary
            assert STALLS[0] < long.min() and long.max() <= STALLS[1] + 1.0 / SLOW_RATE
            assert STALLS[0] < summary["longest_ended_at_s"] < STALLS[1]
