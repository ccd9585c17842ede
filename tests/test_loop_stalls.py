"""The loop on a host that stalls (tests/virtual_host.py): this VM's worst minutes, its vCPU
preempted for 1-3.8 ms at a time, reproduced exactly in virtual wall time, with the robot
moving on meanwhile. The control must come through them converged, as it does on a quiet
host; the law's one-step deadbeat, held over the periods the host skipped, did not
(loop.hold_aware = false)."""

from __future__ import annotations

import numpy as np
import pytest

from mobets.core.config import load_config, load_scenario, scenario_path
from mobets.loop.rows import columns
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
