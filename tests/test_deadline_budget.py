"""The host's verdict on its own deadlines (mobets/run/deadlines.py): a completed real-time
run that skipped more than loop.max_missed_fraction of them, or more than
loop.max_missed_fraction_second of its worst second's, ends as an overrun, exit 8."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from mobets.core.config import LoopConfig
from mobets.exits import Exit, exit_for
from mobets.run.deadlines import hold_summary, judge_deadlines, missed_fraction
from run_rig import ATTEMPTS, _act_mid_run, _assert_no_traceback, _loop_process, _metrics, _timing_trouble


LOOP = LoopConfig(rate_hz=250)


def _result(ticks: int, missed: int, exit: str = "completed") -> dict:
    return {"exit": exit, "exit_reason": "end of the trajectory", "ticks": ticks, "missed": missed, "wall_s": 4.0}


def _budget(whole: float, second: float = 1.0) -> LoopConfig:
    return LOOP.model_copy(update={"max_missed_fraction": whole, "max_missed_fraction_second": second})


def test_the_holds_are_told_in_periods_with_how_many_were_long_and_where_the_longest_ended():
    """The first row has no torque before it (NaN); a hold past 1.5 periods is long."""
    t = np.arange(8) * 0.004
    s = hold_summary(t, np.array([np.nan, 1.0, 1.02, 0.98, 1.7, 0.3, 1.0, 2.4]))
    assert s["p50"] == 1.0 and 1.7 < s["p99"] < 2.4 and s["max"] == 2.4
    assert s["long"] == 2 and s["long_over"] == 1.5 and s["longest_ended_at_s"] == pytest.approx(0.028)
    assert hold_summary(t, np.full(8, np.nan)) is None  # lock-step's and simulate's rows have none


def test_the_budget_is_a_share_of_every_deadline_run_or_skipped():
    # 1000 deadlines: 950 run, 50 skipped is 5.0 %, the default budget's edge, still kept
    assert LOOP.max_missed_fraction == 0.05
    assert missed_fraction(_result(950, 50)) == 0.05
    assert judge_deadlines(_result(950, 50), LOOP, lockstep=False)["exit"] == "completed"
    over = judge_deadlines(_result(949, 51), LOOP, lockstep=False)
    assert over["exit"] == "overrun" and exit_for(over["exit"]) is Exit.OVERRUN == 8
    assert over["exit_reason"].startswith("the host missed 51 of 1000 deadlines (5.1 %; "
                                          "loop.max_missed_fraction = 5 %)")
    assert "a quieter host or a lower --rate" in over["exit_reason"]
    assert {k: v for k, v in over.items() if not k.startswith("exit")} == \
        {k: v for k, v in _result(949, 51).items() if not k.startswith("exit")}


def test_lockstep_and_runs_that_ended_otherwise_keep_their_outcome():
    burst = {"from_s": 1.0, "missed": 200, "deadlines": 250}
    assert judge_deadlines(_result(10, 990), LOOP, lockstep=True, worst_second=burst)["exit"] == "completed"
    for outcome in ("safe_stop", "emulator_lag", "interrupted", "stopped"):
        assert judge_deadlines(_result(10, 990, outcome), LOOP, False, burst)["exit"] == outcome
    assert missed_fraction({"exit": "completed"}) == 0.0  # a loop that never ticked


@given(st.integers(0, 10_000), st.integers(0, 10_000), st.integers(0, 10_000), st.floats(0, 1))
def test_skipping_more_of_the_same_deadlines_never_mends_a_verdict(ticks, missed, more, budget):
    fewer_run = max(ticks - more, 0)
    moved = ticks - fewer_run  # the same deadlines, more of them skipped
    before = judge_deadlines(_result(ticks, missed), _budget(budget), lockstep=False)["exit"]
    after = judge_deadlines(_result(fewer_run, missed + moved), _budget(budget), lockstep=False)["exit"]
    assert not (before == "overrun" and after == "completed")
    if ticks + missed and missed == 0:
        assert before == "completed"  # a run that kept every deadline is never an overrun


def test_a_burst_the_whole_runs_budget_hides_is_judged_on_its_second():
    # 2500 deadlines, 118 skipped (4.7 %, within 5 %), 51 of them in the last second's 250
    run = _result(2383, 118)
    assert LOOP.max_missed_fraction_second == 0.10
    assert judge_deadlines(run, LOOP, False)["exit"] == "completed"  # no worst second told: the total alone
    over = judge_deadlines(run, LOOP, False, {"from_s": 8.94, "missed": 51, "deadlines": 250})
    assert over["exit"] == "overrun" and exit_for(over["exit"]) is Exit.OVERRUN
    assert over["exit_reason"] == (
        "the host missed 51 of 250 deadlines in the second from t = 8.9 s (20.4 %; "
        "loop.max_missed_fraction_second = 10 %): the run tracked there the host's stalls, not the controller; "
        "give the loop a quieter host or a lower --rate")
    # at the budget's edge it is kept; past the whole run's budget, the whole run is what it names
    assert judge_deadlines(run, LOOP, False, {"from_s": 8.94, "missed": 25, "deadlines": 250})["exit"] == "completed"
    whole = judge_deadlines(_result(2000, 500), LOOP, False, {"from_s": 0.0, "missed": 250, "deadlines": 250})
    assert whole["exit_reason"].startswith("the host missed 500 of 2500 deadlines (20.0 %; loop.max_missed_fraction")


@given(st.integers(0, 250), st.integers(0, 250), st.integers(1, 250), st.floats(0, 1))
def test_a_worse_second_never_mends_a_verdict(missed, more, deadlines, budget):
    missed = min(missed, deadlines)
    worse = min(missed + more, deadlines)
    judge = lambda n: judge_deadlines(_result(10_000, 0), _budget(1.0, budget), False,  # noqa: E731
                                      {"from_s": 0.0, "missed": n, "deadlines": deadlines})["exit"]
    assert not (judge(missed) == "overrun" and judge(worse) == "completed")
    assert judge(0) == "completed"


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("overrun")


STALL_S = 0.03  # under the wheel boards' 50 ms watchdog, over seven periods at 250 Hz


BUDGETS = {  # the budget the stall passes
    "whole": ["--set", "loop.max_missed_fraction=0.001"],
    "second": ["--set", "loop.max_missed_fraction=1", "--set", "loop.max_missed_fraction_second=0.01"],
}


@pytest.mark.parametrize("budget", BUDGETS)
def test_a_run_whose_host_stalled_past_the_budget_ends_as_an_overrun_with_its_files(work, budget):
    """The loop's process SIGSTOPped for 30 ms mid-run: it wakes to deadlines passed and
    skips them. Under a budget of 0.1 % of a 3 s run's 750 deadlines, or of 1 % of its
    worst second's 250, the run ends with exit 8 and the one line, and its metrics and
    timeseries are written."""
    def stall(proc):
        loop = _loop_process(proc)
        os.kill(loop, signal.SIGSTOP)
        time.sleep(STALL_S)
        os.kill(loop, signal.SIGCONT)

    args = ["run", "--emulate", "--viewer", "none", "--rate", "250", "--duration", "3", *BUDGETS[budget]]
    for attempt in range(1, ATTEMPTS + 1):
        out = work / f"stalled-{budget}{attempt}"
        signalled, rc, _, stderr = _act_mid_run(args, out, work, stall)
        trouble = rc != 8 and _timing_trouble(rc, stderr)  # the machine's, not the stall's (CI: exit 5 at t = 0)
        assert signalled or trouble, stderr
        if signalled and not trouble:
            break
        if attempt == ATTEMPTS:
            pytest.skip(f"the host's timing stopped {ATTEMPTS} attempts, the last: {stderr.strip().splitlines()[-1]}")
        print(f"attempt {attempt} stopped on the host's timing: {stderr.strip().splitlines()[-1]}; run again")
    assert rc == 8, stderr
    _assert_no_traceback(stderr)
    m = _metrics(out)
    # 30 ms at 250 Hz passes 7 deadlines; a stop that began while the loop slept toward the
    # next one ends on the seventh's tick, which runs (here once: 6 missed)
    assert m["exit"] == "overrun" and m["exit_code"] == 8 and m["loop"]["missed"] >= int(STALL_S * 250) - 1
    line = [ln for ln in stderr.splitlines() if ln.startswith("mobets: overrun: ")]
    assert line == [f"mobets: overrun: {m['exit_reason']}"], stderr
    worst = m["loop"]["worst_second"]
    assert worst["missed"] >= int(STALL_S * 250) - 1 and worst["deadlines"] == 250
    loop = m["loop"]
    told = f"{loop['missed']} of {loop['missed'] + loop['ticks']} deadlines (" if budget == "whole" else \
        f"{worst['missed']} of 250 deadlines in the second from t = {worst['from_s']:.1f} s ("
    assert m["exit_reason"].startswith(f"the host missed {told}"), m["exit_reason"]
    assert (out / "timeseries.csv").exists() and m["emulator"]["torque_on_at_exit"] == []
