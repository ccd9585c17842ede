"""The fault matrix (docs/reliability.md): each case's stated outcome, held.

Each row is a lock-step run of the control loop on the real drivers and bytes with the
fault attached as `mobets run --emulate --lockstep --fault ...` attaches it (fault_rig:
in this process, over null modems, so that twenty cases cost twenty runs and not sixty
processes). Every row ends with every motor off, seen from the devices' side. The kills
and the hung host are real-time cases in test_run_kills.py. docs/reliability.md names, for
each of its rows, the test here (or there) that holds it; test_every_row_of_the_doc_is_held
checks that those exist.
"""

from __future__ import annotations

import multiprocessing as mp
import re
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from fault_rig import Outcome, run_with_faults

DOC = Path(__file__).resolve().parents[1] / "docs" / "reliability.md"
FAULT_FREE_RMS_MM = 0.25  # after convergence, 0.6 s at 250 Hz (0.231 measured)


@dataclass(frozen=True)
class Case:
    faults: tuple[str, ...]
    expect: str  # "rides" (completes and converges), "completes", "same" (as fault-free), "stops"
    rms_mm: float = 0.5  # rides: the largest RMS after convergence allowed
    says: tuple[str, ...] = ()  # stops: what the reason must name
    run: dict = field(default_factory=dict)  # run_with_faults' options
    unreachable: tuple[str, ...] = ()  # motors the host cannot switch off (may be on at the end): their watchdogs do


def drops(bus: str, p: float, expect: str = "rides", rms_mm: float = 0.5) -> Case:
    return Case((f"drop:bus={bus},p={p}",), expect, rms_mm)


ROWS = {
    "drop-dynamixel-1": drops("dynamixel", 0.01),
    "drop-dynamixel-5": drops("dynamixel", 0.05),
    "drop-dynamixel-20": drops("dynamixel", 0.2, rms_mm=1.0),
    "drop-can-1": drops("can", 0.01),
    "drop-can-5": drops("can", 0.05),
    "drop-can-20": drops("can", 0.2, expect="completes"),
    "corrupt-dynamixel-1": Case(("corrupt:bus=dynamixel,p=0.01",), "rides"),
    "corrupt-dynamixel-5": Case(("corrupt:bus=dynamixel,p=0.05",), "rides"),
    # slcan carries no checksum: a flip that leaves a well-formed line is a wrong value
    # (docs/reliability.md), which may cost the run its convergence
    "corrupt-can-1": Case(("corrupt:bus=can,p=0.01",), "completes"),
    "corrupt-can-5": Case(("corrupt:bus=can,p=0.05",), "completes"),
    "noise-dynamixel": Case(("noise:bus=dynamixel,p=0.001",), "rides"),
    "noise-can": Case(("noise:bus=can,p=0.001",), "rides"),
    **{f"delay-{bus}-{ms}": Case((f"delay:bus={bus},ms={ms}",), "same")
       for bus in ("dynamixel", "can") for ms in (1, 3, 10)},
    "xbee-outage-100ms": Case(("drop:bus=dynamixel,p=1,from=0.5,to=0.6",), "stops",
                              says=("10 consecutive failed reads", "servo(s) 1, 2, 3 did not answer"),
                              run={"link": "xbee", "rate_hz": 100.0, "duration_s": 1.5}),
    "xbee-outage-100ms-budget": Case(("drop:bus=dynamixel,p=1,from=0.5,to=0.6",), "completes",
                                     run={"link": "xbee", "rate_hz": 100.0, "duration_s": 1.5,
                                          "overrides": ("loop.max_consecutive_failures=20", "loop.max_stale_ms=150")}),
    "xbee-outage-2s": Case(("drop:bus=dynamixel,p=1,from=0.5,to=2.5",), "stops",
                           says=("no good read for 150.0 ms", "did not answer"),
                           run={"link": "xbee", "rate_hz": 100.0, "duration_s": 3.0,
                                "overrides": ("loop.max_consecutive_failures=20", "loop.max_stale_ms=150")}),
    "silent-servo": Case(("silent:id=2,from=0.3",), "stops", says=("servo(s) 2 did not answer",),
                         unreachable=("servo_2",)),
    "silent-wheel-board": Case(("silent:board=left,from=0.3",), "stops", says=("left wheel board did not answer",),
                               unreachable=("wheel_2",)),
    "servo-overload": Case(("hwerror:id=1,at=0.3,kind=overload",), "stops", says=("DeviceError", "servo 1", "overload")),
    "servo-overheat": Case(("hwerror:id=2,at=0.3,kind=overheat",), "stops", says=("DeviceError", "servo 2", "overheating")),
    "servo-voltage": Case(("hwerror:id=3,at=0.3,kind=voltage",), "stops", says=("DeviceError", "servo 3", "voltage")),
    "wheel-board-fault": Case(("hwerror:board=right,at=0.3,kind=overcurrent",), "stops",
                              says=("BoardFault", "right OVERCURRENT")),
}


ROWS_AT_ONCE = 2  # lock-step runs are deterministic, whatever else the cores do: one per core


def _run_row(tmp: Path, name: str) -> Outcome:
    case = ROWS[name] if name else Case((), "rides")
    return run_with_faults(tmp, case.faults, **case.run)


@pytest.fixture(scope="module")
def outcomes(request, tmp_path_factory) -> dict[str, Future]:
    """Every selected row (and the fault-free run, under ""), started at once on a pool of
    fresh processes; a test waits for its own."""
    selected = [item.callspec.params["name"] for item in request.session.items
                if item.module is request.module and item.originalname == "test_row"]
    pool = ProcessPoolExecutor(ROWS_AT_ONCE, mp_context=mp.get_context("spawn"))
    futures = {name: pool.submit(_run_row, tmp_path_factory.mktemp(name or "fault-free"), name)
               for name in ["", *selected]}
    yield futures
    pool.shutdown(cancel_futures=True)


@pytest.fixture(scope="module")
def fault_free(outcomes) -> Outcome:
    return outcomes[""].result()


@pytest.mark.parametrize("name", list(ROWS))
def test_row(name, outcomes, fault_free):
    case = ROWS[name]
    o = outcomes[name].result()
    print(f"{name}: {o.exit} ({o.exit_code}) after {o.ticks} ticks: {o.reason}; converged {o.converged}"
          + (f" at {o.metrics['tracking']['convergence_time_s']:.3f} s" if o.converged else "")
          + (f", after convergence RMS/max {o.after_convergence_mm[0]:.3f}/{o.after_convergence_mm[1]:.3f} mm"
             if o.converged else "") + f"; bus {o.counters}")
    # The host switches off every motor it can reach; one it cannot, its own watchdog stops.
    assert set(o.torque_on) <= set(case.unreachable), f"motors left on: {o.torque_on}"
    assert o.after_watchdogs == (), f"motors still driving after their watchdogs: {o.after_watchdogs}"
    if case.expect == "stops":
        assert (o.exit, o.exit_code) == ("safe_stop", 3), o.reason
        assert all(s in o.reason for s in case.says), o.reason
        return
    assert (o.exit, o.exit_code) == ("completed", 0), o.reason
    if case.expect == "same":  # lock-step waits for a late reply: nothing changes
        assert o.metrics["tracking"] == fault_free.metrics["tracking"]
        assert o.metrics["control"] == fault_free.metrics["control"]
    elif case.expect == "rides":
        assert o.converged
        assert o.after_convergence_mm[0] <= case.rms_mm, o.after_convergence_mm


def test_the_fault_free_run_is_what_the_rows_are_measured_against(fault_free):
    assert fault_free.exit == "completed" and fault_free.converged
    assert fault_free.after_convergence_mm[0] <= FAULT_FREE_RMS_MM


def test_every_row_of_the_doc_is_held():
    """Each row of docs/reliability.md names the test that holds it, and that test exists."""
    text = DOC.read_text()
    named = re.findall(r"`(test_[a-z0-9_]+\.py)::([A-Za-z0-9_]+)(?:\[([^\]]+)\])?`", text)
    assert len(named) >= len(ROWS), "docs/reliability.md names fewer tests than the matrix has rows"
    here = Path(__file__).parent
    for module, function, param in named:
        source = (here / module).read_text()
        assert re.search(rf"^def {function}\(", source, re.M), f"{module}::{function} does not exist"
        if module == Path(__file__).name and function == "test_row":
            assert param in ROWS, f"no row {param!r} in ROWS"
    rows_named = {p for m, fn, p in named if fn == "test_row"}
    assert rows_named == set(ROWS), f"rows without a line in the doc: {sorted(set(ROWS) - rows_named)}"
