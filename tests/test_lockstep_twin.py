"""A real-time run judged by its lock-step twin (mobets/run/lockstep_twin.py): the twin is
the same run, asked for whole, in lock-step with the delays the real-time run measured;
real time must converge where the twin does and track within loop.max_rms_over_lockstep
times its RMS after convergence, or the run ends off lock-step, exit 9."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from mobets.cli import cli
from mobets.cli.options import emulation_request
from mobets.core.config import LoopConfig
from mobets.emulation import EmulationRequest
from mobets.exits import Exit, exit_for
from mobets.report.figures import figure_order
from mobets.run.lockstep_twin import against_line, compare, off_reason, playable, twin_argv, twin_request, unplayable
from mobets.run.request import RunRequest
from run_rig import _assert_no_traceback, _metrics, _realtime_run, _run

LOOP = LoopConfig(rate_hz=250)
DELAYS = {"read": 0.0, "write": 1.84, "wheels": 0.13}


def _request(**emulation) -> RunRequest:
    asked = EmulationRequest(config_path=Path("lab.toml"), scenario_path=Path("configs/scenarios/heavy.toml"),
                             overrides=("controller.boundary_layer=0.01",), protocol=1, faults=("drop:bus=can,p=0.01",),
                             rate_hz=250.0, **emulation)
    return RunRequest(controller="nftsm", duration_s=3.0, rate_hz=250.0, out_dir=Path("/tmp/rt"), emulation=asked,
                      against_lockstep=True)


def test_the_twin_is_the_same_emulation_in_lockstep_with_the_delays_measured():
    asked = _request().emulation
    latency = playable(DELAYS, 250.0)
    assert latency == (0.0, 1.84, 0.13)
    twin = twin_request(asked, latency)
    assert twin == EmulationRequest(**{**asked.__dict__, "lockstep": True, "latency_ms": (0.0, 1.84, 0.13)})
    # lock-step plays delays within a period only (4 ms at 250 Hz): a run with longer ones has no twin
    assert playable({"read": 0.0, "write": 4.5, "wheels": 0.1}, 250.0) is None
    assert playable({"read": 0.0, "write": 1.0, "wheels": 4.2}, 250.0) is None
    assert playable(None, 250.0) is None
    c = unplayable({"read": 0.0, "write": 4.5, "wheels": 0.1}, 250.0, LOOP)
    assert c["verdict"] == "no_twin" and against_line(c) == (
        "  against lock-step: no comparison (its servos' state was 4.50 ms old when its torque acted, its boards' "
        "4.60 ms, and lock-step plays delays within a period (4.00 ms) only)")


def test_the_twins_command_line_asks_for_the_twin_whole():
    req = _request()
    command = cli.commands["run"]
    argv = twin_argv(req, playable(DELAYS, 250.0))
    assert argv[0] == "run"
    with command.make_context("run", argv[1:]) as ctx:
        params = ctx.params
    assert params["emulate"] and params["lockstep"] and not params["against_lockstep"]
    assert params["controller"] == "nftsm" and params["duration"] == 3.0
    assert params["out_dir"] == Path("/tmp/rt/lockstep") and params["viewer"].mode == "none"
    assert not params["figures"]  # the real-time run's figures overlay the twin
    assert emulation_request(params, params["rate"]) == twin_request(req.emulation, (0.0, 1.84, 0.13))


def _tracked(rms: float, converged: bool = True, exit: str = "completed") -> dict:
    """metrics.json's tracking as metrics.py writes it: unconverged, "after convergence"
    is the whole run's RMS, and there is no steady stretch."""
    steady = {"from_s": 1.2, "rms_mm": rms, "max_mm": 0.4} if converged else None
    return {"exit": exit, "tracking": {"converged": converged, "ee_rms_mm_after_convergence": rms, "steady": steady}}


def test_real_time_within_the_budget_of_its_twin_is_kept():
    c = compare(_tracked(0.208), _tracked(0.169), LOOP, (0.0, 1.84, 0.13))
    assert c["verdict"] == "within" and c["ratio"] == pytest.approx(0.208 / 0.169)
    assert c["latency_ms"] == [0.0, 1.84, 0.13] and c["dir"] == "lockstep"
    assert against_line(c) == ("  against lock-step: real time 0.208 mm RMS after convergence, steady 0.208 / "
                               "0.400 max; lock-step 0.169 mm RMS after convergence, steady 0.169 / 0.400 max "
                               "(x1.23); in lockstep/")


def test_real_time_past_the_budget_or_unconverged_where_the_twin_converged_is_off():
    off = compare(_tracked(0.94), _tracked(0.19), LOOP, None)
    assert off["verdict"] == "off" and exit_for("off_lockstep") is Exit.OFF_LOCKSTEP == 9
    assert off_reason(off).startswith("real time tracked 0.940 mm RMS after convergence, 4.95x its lock-step twin's "
                                      "0.190 mm (loop.max_rms_over_lockstep = 1.5) with the same delays")
    stalled = {**_tracked(0.94), "loop": {"holds": {"p50": 1.0, "p99": 1.4, "max": 1.63, "long": 12,
                                                    "long_over": 1.5, "longest_ended_at_s": 2.344}}}
    assert off_reason(compare(stalled, _tracked(0.19), LOOP, None)).startswith(
        "real time tracked 0.940 mm RMS after convergence, 4.95x its lock-step twin's 0.190 mm "
        "(loop.max_rms_over_lockstep = 1.5) with the same delays, and the host held 12 of its torques past 1.5 "
        "periods (the longest 1.63, to t = 2.34 s): the run tracked the machine's timing")
    lost = compare(_tracked(3.2, converged=False), _tracked(0.19), LOOP, None)
    assert lost["verdict"] == "off" and lost["ratio"] is None
    assert off_reason(lost).startswith("real time never converged, where its lock-step twin did (0.190 mm")
    assert "real time never converged; lock-step 0.190 mm" in against_line(lost)
    # the twin did not converge either: the controller could not, whatever the host did
    for rt in (_tracked(30.0, False), _tracked(0.5)):
        neither = compare(rt, _tracked(12.0, False), LOOP, None)
        assert neither["verdict"] == "within" and neither["ratio"] is None


def test_a_twin_that_did_not_complete_judges_nothing():
    for twin in ({"exit": "no_metrics", "exit_reason": "the lock-step twin wrote no metrics (exit 4: ...)"},
                 _tracked(0.19, exit="safe_stop"), {"exit": "interrupted", "exit_reason": "interrupted"}):
        c = compare(_tracked(5.0, converged=False), twin, LOOP, None)
        assert c["verdict"] == "no_twin"
        assert against_line(c) == f"  against lock-step: no comparison ({twin.get('exit_reason')})"


@given(st.floats(0.01, 100), st.floats(0.01, 100), st.floats(0.01, 100), st.floats(0.1, 10))
def test_a_worse_real_time_never_mends_the_verdict(rms, more, twin_rms, budget):
    loop = LOOP.model_copy(update={"max_rms_over_lockstep": budget})
    before = compare(_tracked(rms), _tracked(twin_rms), loop, None)["verdict"]
    after = compare(_tracked(rms + more), _tracked(twin_rms), loop, None)["verdict"]
    assert not (before == "off" and after == "within")
    assert compare(_tracked(twin_rms), _tracked(twin_rms), loop, None)["verdict"] == ("within" if budget >= 1 else "off")


# --- end to end: the real stack over ptys, both runs ---------------------------------------

CASES = {  # the budget (wide: a loaded host's tracking is no finding of this test), the exit, the outcome
    "within": (["--set", "loop.max_rms_over_lockstep=1000"], 0, "completed"),
    "off": (["--set", "loop.max_rms_over_lockstep=0.01", "--figures"], 9, "off_lockstep"),
}


@pytest.mark.parametrize("case", CASES)
def test_a_real_time_run_is_judged_by_its_lockstep_twin(tmp_path, case):
    """2 s at 250 Hz in real time, then the same in lock-step with its delays, in
    <out>/lockstep/. Within the budget it completes; under an impossible one (a hundredth
    of the twin's RMS) it ends off lock-step, exit 9, in one line, its files written.
    (A host too loaded to converge ends off lock-step under any budget: as an overrun or
    an emulator's lag, it is run again.)"""
    settings, code, outcome = CASES[case]
    out = tmp_path / "rt"
    r = _realtime_run(["run", "--emulate", "--viewer", "none", "--rate", "250", "--duration", "2",
                       "--against-lockstep", *settings], out, Path.cwd())
    assert r.returncode == code, r.stderr
    _assert_no_traceback(r.stderr)
    m = _metrics(out)
    c = m["against_lockstep"]
    twin = _metrics(out / "lockstep")
    assert twin["lockstep"] and twin["exit"] == "completed" and twin["duration_s"] == 2.0
    assert c["lockstep"]["rms_after_mm"] == twin["tracking"]["ee_rms_mm_after_convergence"]
    assert c["realtime"]["rms_after_mm"] == m["tracking"]["ee_rms_mm_after_convergence"]
    delays = m["loop"]["delays_ms"]
    assert c["latency_ms"] == pytest.approx([delays["read"], delays["write"], delays["wheels"]])
    assert m["exit"] == outcome and m["exit_code"] == code
    assert "  against lock-step: real time " in r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("mobets: off lock-step: ")]
    assert lines == ([f"mobets: off lock-step: {m['exit_reason']}"] if case == "off" else []), r.stderr
    assert m["emulator"]["torque_on_at_exit"] == []
    if case == "off":  # a run that ended off its twin is drawn too, with the twin overlaid
        report = (out / "figures" / "report.md").read_text()
        assert "**ESO-NFTSM (emulate)**" in report and "**ESO-NFTSM (emulate, lock-step)**" in report, report[:600]
        assert sorted(p.stem for p in (out / "figures").glob("*.png")) == sorted(stem for stem, _ in figure_order())
        assert not (out / "lockstep" / "figures").exists()  # the twin draws none of its own


def test_against_lockstep_needs_a_real_time_emulated_run(tmp_path):
    for extra in (["--emulate", "--lockstep"], ["--port", "/dev/null", "--can", "slcan:/dev/null"]):
        r = _run(["run", *extra, "--against-lockstep", "--out", tmp_path / "x"], cwd=Path.cwd())
        assert r.returncode == 2 and "--against-lockstep needs --emulate in real time" in r.stderr, r.stderr
        _assert_no_traceback(r.stderr)
