"""A real-time run against its lock-step twin: `mobets run --emulate --against-lockstep`.

A real-time run that completed within its deadline budgets, its emulator on time, can
still have tracked the machine rather than the controller: a host frozen a period at a
time between its reads and its writes skips no deadline (tests/virtual_host.py: at
125 Hz, 4-10 ms freezes, none missed, 3.9 mm RMS). Lock-step is the same stack, byte for
byte, with no clock to fall behind; played with the delays the real-time run measured
(its `loop.delays_ms`), it is what the controller alone gives. So the twin is that run,
in `<out>/lockstep/`, and the real-time run is judged against it: it must converge if
the twin does, and track within `loop.max_rms_over_lockstep` times the twin's RMS after
convergence. Past that it ends as "off_lockstep" (exit 9), its files written as any
run's.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from mobets.core.config import LoopConfig
from mobets.emulation import EmulationRequest
from mobets.outputs import METRICS_FILE
from mobets.run.deadlines import REMEDY
from mobets.run.request import RunRequest

TWIN_DIR = "lockstep"


def twin_timeout_s(duration_s: float) -> float:
    """A hung twin must not hang the run: lock-step runs ~1-2 s a second of path here
    (500 Hz), start-up ~3 s; ten times that and more on a slow hour."""
    return 120.0 + 20.0 * duration_s


def playable(delays_ms: dict | None, rate_hz: float) -> tuple[float, float, float] | None:
    """The real-time run's delays as lock-step's --latency-ms, or None when it cannot play
    them (within a period only; a run without a fresh sample has none)."""
    if not delays_ms or max(delays_ms["write"], delays_ms["wheels"]) >= 1e3 / rate_hz:
        return None
    return delays_ms["read"], delays_ms["write"], delays_ms["wheels"]


def twin_request(emulation: EmulationRequest, latency_ms: tuple[float, float, float]) -> EmulationRequest:
    """The emulator's request for the twin: the same, in lock-step, with those delays."""
    return dataclasses.replace(emulation, lockstep=True, latency_ms=latency_ms)


def twin_argv(req: RunRequest, latency_ms: tuple[float, float, float]) -> list[str]:
    """`mobets run` arguments of the twin: the same configuration, scenario, overrides,
    controller, rate and duration, in lock-step, into `<out>/lockstep/`, no viewer, and
    no figures of its own (the run's figures overlay it)."""
    assert req.emulation is not None
    return ["run", "--emulate", "--controller", req.controller, "--duration", repr(req.duration_s),
            "--out", str(req.out_dir / TWIN_DIR), "--viewer", "none", "--no-figures",
            *twin_request(req.emulation, latency_ms).argv()]


def run_twin(req: RunRequest, latency_ms: tuple[float, float, float]) -> dict:
    """Run the twin; its metrics, or {"exit": ..., "exit_reason": ...} when it gave none.
    It has a session of its own, so that a Ctrl-C at the terminal reaches it once, from
    here: a Ctrl-C or SIGTERM meanwhile ends it as an interrupted run (its motors off, its
    files written), and is raised again."""
    folder = req.out_dir / TWIN_DIR
    shutil.rmtree(folder, ignore_errors=True)  # an earlier twin's metrics must not pass for this one's
    exe = Path(sys.executable).parent / "mobets"
    proc = subprocess.Popen([str(exe), *twin_argv(req, latency_ms)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    timeout = twin_timeout_s(req.duration_s)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _end(proc)
        return {"exit": "timeout", "exit_reason": f"the lock-step twin ran past {timeout:.0f} s"}
    except KeyboardInterrupt:
        _end(proc)
        raise
    try:
        return json.loads((folder / METRICS_FILE).read_text())
    except (OSError, ValueError):
        last = (err.strip().splitlines() or ["it said nothing"])[-1]
        reason = f"the lock-step twin wrote no metrics (exit {proc.returncode}: {last})"
        return {"exit": "no_metrics", "exit_reason": reason}


def _end(proc: subprocess.Popen) -> None:
    """SIGTERM, a run's Ctrl-C, which writes what ran; a second Ctrl-C here is ignored,
    so the twin is waited for, not left behind."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        proc.terminate()
        try:
            proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    finally:
        signal.signal(signal.SIGINT, previous)


def _side(m: dict) -> dict:
    tracking = m.get("tracking") or {}
    converged = bool(tracking.get("converged"))
    # unconverged, metrics.py's "after convergence" is the whole run's: not a figure to compare
    return {"converged": converged, "rms_after_mm": tracking.get("ee_rms_mm_after_convergence") if converged else None,
            "steady": tracking.get("steady"), "holds": (m.get("loop") or {}).get("holds")}


def compare(realtime: dict, twin: dict, loop: LoopConfig, latency_ms: tuple[float, ...] | None) -> dict:
    """The comparison metrics.json keeps (`against_lockstep`): both runs' convergence and
    RMS after it, their ratio, and the verdict: "within", "off" (real time unconverged
    where the twin converged, or past the budget), or "no_twin" (the twin did not
    complete: nothing to judge by). A twin that did not converge either says the
    controller could not, whatever the host did: "within"."""
    out = {"dir": TWIN_DIR, "twin_exit": twin.get("exit"), "latency_ms": list(latency_ms) if latency_ms else None,
           "realtime": _side(realtime), "lockstep": _side(twin), "max_rms_over_lockstep": loop.max_rms_over_lockstep}
    if twin.get("exit") != "completed" or not twin.get("tracking"):
        return {**out, "verdict": "no_twin", "reason": twin.get("exit_reason")}
    rt, ls = out["realtime"], out["lockstep"]
    out["ratio"] = rt["rms_after_mm"] / ls["rms_after_mm"] if rt["converged"] and ls["converged"] else None
    off = (ls["converged"] and not rt["converged"]) or (out["ratio"] is not None
                                                         and out["ratio"] > loop.max_rms_over_lockstep)
    return {**out, "verdict": "off" if off else "within"}


def unplayable(delays_ms: dict | None, rate_hz: float, loop: LoopConfig) -> dict:
    """The comparison of a run whose delays lock-step cannot play: no twin, no verdict."""
    if not delays_ms:
        reason = "the run had no fresh sample to measure its delays by"
    else:
        reason = (f"its servos' state was {delays_ms['write']:.2f} ms old when its torque acted, its boards' "
                  f"{delays_ms['write'] + delays_ms['wheels']:.2f} ms, and lock-step plays delays within a period "
                  f"({1e3 / rate_hz:.2f} ms) only")
    return {"dir": None, "twin_exit": None, "latency_ms": None, "max_rms_over_lockstep": loop.max_rms_over_lockstep,
            "verdict": "no_twin", "reason": reason}


def off_reason(c: dict) -> str:
    """The one line of a run that ended off its twin."""
    rt, ls = c["realtime"], c["lockstep"]
    if ls["converged"] and not rt["converged"]:
        what = f"never converged, where its lock-step twin did ({ls['rms_after_mm']:.3f} mm RMS after convergence)"
    else:
        what = (f"tracked {rt['rms_after_mm']:.3f} mm RMS after convergence, {c['ratio']:.2f}x its lock-step twin's "
                f"{ls['rms_after_mm']:.3f} mm (loop.max_rms_over_lockstep = {c['max_rms_over_lockstep']:g})")
    return (f"real time {what} with the same delays{_long_holds(rt.get('holds'))}: the run tracked the machine's "
            f"timing, not the controller; {REMEDY}")


def _long_holds(holds: dict | None) -> str:
    """What the host did that lock-step's constant delays do not: torques held long."""
    if not holds or not holds["long"]:
        return ""
    return (f", and the host held {holds['long']} of its torques past {holds['long_over']:g} periods (the longest "
            f"{holds['max']:.2f}, to t = {holds['longest_ended_at_s']:.2f} s)")


def against_line(c: dict) -> str:
    """The summary's line: both figures side by side, whatever the verdict."""
    if c["verdict"] == "no_twin":
        return f"  against lock-step: no comparison ({c['reason']})"

    def figure(side: dict) -> str:
        if not side["converged"]:
            return "never converged"
        steady = side.get("steady") or {}
        tail = "" if steady.get("rms_mm") is None else f", steady {steady['rms_mm']:.3f} / {steady['max_mm']:.3f} max"
        return f"{side['rms_after_mm']:.3f} mm RMS after convergence{tail}"

    ratio = f" (x{c['ratio']:.2f})" if c.get("ratio") is not None else ""
    return (f"  against lock-step: real time {figure(c['realtime'])}; lock-step {figure(c['lockstep'])}{ratio}; "
            f"in {c['dir']}/")
