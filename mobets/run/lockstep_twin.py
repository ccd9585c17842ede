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
import subprocess
import sys
from pathlib import Path

from mobets.core.config import LoopConfig
from mobets.emulation import EmulationRequest
from mobets.outputs import METRICS_FILE
from mobets.run.request import RunRequest

TWIN_DIR = "lockstep"
TWIN_TIMEOUT_S = 1800.0  # a 10 s path at 500 Hz is ~15 s here; a hung twin must not hang the run


def twin_request(emulation: EmulationRequest, delays_ms: dict | None, rate_hz: float) -> EmulationRequest:
    """The emulator's request for the twin: lock-step, with the real-time run's delays
    when lock-step can play them (within a period; otherwise none, and the twin says
    less)."""
    latency = None
    if delays_ms and max(delays_ms["write"], delays_ms["wheels"]) < 1e3 / rate_hz:
        latency = (delays_ms["read"], delays_ms["write"], delays_ms["wheels"])
    return dataclasses.replace(emulation, lockstep=True, latency_ms=latency)


def twin_argv(req: RunRequest, delays_ms: dict | None) -> list[str]:
    """`mobets run` arguments of the twin: the same configuration, scenario, overrides,
    controller, rate and duration, in lock-step, into `<out>/lockstep/`, no viewer."""
    assert req.emulation is not None
    return ["run", "--emulate", "--controller", req.controller, "--duration", repr(req.duration_s),
            "--out", str(req.out_dir / TWIN_DIR), "--viewer", "none",
            *twin_request(req.emulation, delays_ms, req.rate_hz).argv()]


def run_twin(req: RunRequest, delays_ms: dict | None) -> dict:
    """Run the twin; its metrics, or {"exit": ..., "exit_reason": ...} when it gave none.
    A Ctrl-C or SIGTERM meanwhile ends the twin as an interrupted run (its motors off, its
    files written) and is raised again here."""
    exe = Path(sys.executable).parent / "mobets"
    proc = subprocess.Popen([str(exe), *twin_argv(req, delays_ms)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    try:
        _, err = proc.communicate(timeout=TWIN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        _end(proc)
        return {"exit": "timeout", "exit_reason": f"the lock-step twin ran past {TWIN_TIMEOUT_S:.0f} s"}
    except KeyboardInterrupt:
        _end(proc)
        raise
    try:
        return json.loads((req.out_dir / TWIN_DIR / METRICS_FILE).read_text())
    except (OSError, ValueError):
        last = (err.strip().splitlines() or ["it said nothing"])[-1]
        return {"exit": "no_metrics", "exit_reason": f"the lock-step twin wrote no metrics (exit {proc.returncode}: {last})"}


def _end(proc: subprocess.Popen) -> None:
    proc.terminate()  # SIGTERM: a run's Ctrl-C, which writes what ran
    try:
        proc.communicate(timeout=30.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


def _rms_after(m: dict) -> float | None:
    tracking = m.get("tracking") or {}
    return tracking.get("ee_rms_mm_after_convergence")


def compare(realtime: dict, twin: dict, loop: LoopConfig, latency_ms: tuple[float, ...] | None) -> dict:
    """The comparison metrics.json keeps (`against_lockstep`): both runs' convergence and
    RMS after it, their ratio, and the verdict: "within", "off" (real time past the
    budget), or "no_twin" (the twin did not complete: nothing to judge by)."""
    rt, ls = realtime.get("tracking") or {}, twin.get("tracking") or {}
    out = {"dir": TWIN_DIR, "twin_exit": twin.get("exit"), "latency_ms": list(latency_ms) if latency_ms else None,
           "realtime": {"converged": rt.get("converged"), "rms_after_mm": _rms_after(realtime),
                        "steady": rt.get("steady")},
           "lockstep": {"converged": ls.get("converged"), "rms_after_mm": _rms_after(twin), "steady": ls.get("steady")},
           "max_rms_over_lockstep": loop.max_rms_over_lockstep}
    if twin.get("exit") != "completed" or not ls:
        return {**out, "verdict": "no_twin", "reason": twin.get("exit_reason")}
    a, b = out["realtime"]["rms_after_mm"], out["lockstep"]["rms_after_mm"]
    out["ratio"] = a / b if a is not None and b else None
    lost = bool(ls.get("converged")) and not rt.get("converged")
    off = lost or (out["ratio"] is not None and out["ratio"] > loop.max_rms_over_lockstep)
    return {**out, "verdict": "off" if off else "within"}


def off_reason(c: dict) -> str:
    """The one line of a run that ended off its twin."""
    rt, ls = c["realtime"], c["lockstep"]
    if ls["converged"] and not rt["converged"]:
        what = f"never converged, where its lock-step twin did ({ls['rms_after_mm']:.3f} mm RMS after convergence)"
    else:
        what = (f"tracked {rt['rms_after_mm']:.3f} mm RMS after convergence, {c['ratio']:.2f}x its lock-step twin's "
                f"{ls['rms_after_mm']:.3f} mm (loop.max_rms_over_lockstep = {c['max_rms_over_lockstep']:g})")
    return (f"real time {what} with the same delays: the run tracked the machine's timing, not the controller; "
            "give the loop a quieter host or a lower --rate")


def against_line(c: dict) -> str:
    """The summary's line: both figures side by side, whatever the verdict."""
    if c["verdict"] == "no_twin":
        return f"  against lock-step: no comparison ({c['reason']})"
    rt, ls = c["realtime"], c["lockstep"]

    def figure(side: dict) -> str:
        if side["rms_after_mm"] is None:
            return "never converged"
        steady = side.get("steady") or {}
        tail = f", steady {steady['rms_mm']:.3f} / {steady['max_mm']:.3f} max" if steady.get("rms_mm") is not None else ""
        return f"{side['rms_after_mm']:.3f} mm RMS after convergence{tail}"

    ratio = f" (x{c['ratio']:.2f})" if c.get("ratio") is not None else ""
    return f"  against lock-step: real time {figure(rt)}; lock-step {figure(ls)}{ratio}; in {c['dir']}/"
