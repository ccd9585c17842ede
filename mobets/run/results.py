"""A run's results: the loop's rows and the emulator's ground truth into a Timeseries,
the metrics, and the lines the terminal shows."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.exits import Exit, exit_for
from mobets.loop.rows import columns, loop_health
from mobets.metrics import run_metrics
from mobets.run.lockstep_twin import playable
from mobets.run.request import RunRequest
from mobets.timeseries import Timeseries

if TYPE_CHECKING:
    from mobets.core.model.kinematics import Kinematics

def _truth_rows(truth: dict[str, np.ndarray], rows: dict[str, np.ndarray]) -> np.ndarray:
    """Index of the truth row that holds the true state at each tick: the last physics step
    before the tick's time (both stamped with the system-wide monotonic clock). In
    lock-step that is exactly the state the read saw."""
    idx = np.searchsorted(truth["mono"], rows["mono"][:, 0], side="right") - 1
    return np.clip(idx, 0, len(truth["t"]) - 1)


def _truth_at(truth: dict[str, np.ndarray], names: list[str], mono: np.ndarray) -> np.ndarray:
    """Real time: the true values at each tick's deadline, between the 1 ms frames around
    it (linearly, by robot time: a frame's `mono` is when it was published, a lag after
    the robot time it holds). The reference is for the deadline; the state the read
    returned a millisecond or two later would charge the loop the robot's motion meanwhile."""
    robot_t = truth["t"]
    # mono - t is the physics' origin plus each frame's lag (>= 0, ~0.1 ms): its least is
    # the origin to within a wake-up. Row 0 is the emulator's start row, before the origin.
    lag = truth["mono"][1:] - robot_t[1:]
    origin = float(lag.min()) if len(lag) else float(truth["mono"][0] - robot_t[0])
    at = mono - origin  # the deadline in robot time
    return np.column_stack([np.interp(at, robot_t, truth[n]) for n in names])


def timeseries(rows: np.ndarray, truth: dict | None, lockstep: bool, kin: Kinematics) -> Timeseries:
    c = columns(rows)
    n = len(rows)
    ts = Timeseries.allocate(n)
    ts.rows = n
    ts.t[:] = c["t"][:, 0]
    cols = ts.columns
    cols["theta_meas"][:] = c["theta_meas"]
    cols["theta_d"][:], cols["e1"][:], cols["e2"][:], cols["s"][:] = c["theta_d"], c["e1"], c["e2"], c["s"]
    cols["tau"][:], cols["x3_hat"][:] = c["tau"], c["x3_hat"]
    cols["P_d"][:], cols["pose_d"][:] = c["P_d"], c["pose_d"]
    cols["loop"][:] = loop_health(c)
    if truth is not None:
        k = _truth_rows(truth, c)
        joints = [f"theta_{j}" for j in ("R", "L", "1", "2", "3")]
        if lockstep:
            theta = np.column_stack([truth[n] for n in joints])[k]
            pose = np.column_stack([truth["pose_x"], truth["pose_y"], truth["pose_phi"]])[k]
        else:
            theta = _truth_at(truth, joints, c["mono"][:, 0])
            pose = _truth_at(truth, ["pose_x", "pose_y", "pose_phi"], c["mono"][:, 0])
        f = np.column_stack([truth[f"f_{j}"] for j in ("R", "L", "1", "2", "3")])
        # f over the step that follows the read, the first to carry this tick's torque
        cols["f"][:] = f[np.minimum(k + 1, len(f) - 1)]
    else:  # on the robot the truth is what the sensors say
        theta, pose = c["theta_meas"], c["pose_odom"]
    cols["theta"][:], cols["pose"][:] = theta, pose
    cols["P_e"][:] = np.array([kin.ee_pose(pose[i], theta[i]) for i in range(n)])
    return ts



def header(req: RunRequest, outcome: str, reason: str, code: Exit) -> dict:
    """What every run's metrics.json opens with, one that never started included."""
    return {
        "controller": req.controller,
        "mode": "emulate" if req.emulate else "robot",
        "rate_hz": float(req.rate_hz),
        "duration_s": float(req.duration_s),
        "exit": outcome,
        "exit_reason": reason,
        "exit_code": int(code),
        "scenario": req.scenario_name if req.emulate else "the robot",
        "lockstep": req.lockstep,
    }


def metrics(cfg: MobetsConfig, req: RunRequest, result: dict, ts: Timeseries | None, truth: dict | None,
            dropped: int, status: dict) -> dict:
    ticks = result.get("ticks", 0)
    m = header(req, result["exit"], result["exit_reason"], exit_for(result["exit"]))
    m.update(boundary_layer=cfg.controller.boundary_layer, discretization=cfg.controller.discretization)
    if ts is not None:
        m.update(run_metrics(ts, cfg.metrics.convergence_threshold_mm))
        m["tracking_source"] = "emulator ground truth" if truth is not None else "measured (sensors and odometry)"
    wall = result.get("wall_s") or 0.0
    m["loop"] = {
        "ticks": ticks,
        "missed": result.get("missed", 0),
        "lateness_us": result.get("lateness_us"),
        "sections_us": result.get("sections_us"),
        "sample_to_torque_us": result.get("sample_to_torque_us"),
        "delays_ms": result.get("delays_ms"),
        "cpu_percent": 100.0 * result["cpu_s"] / wall if wall else None,
        "achieved_rate_hz": ticks / wall if wall else None,
        "telemetry_dropped": dropped,
        "deactivate_errors": result.get("deactivate_errors", []),
    }
    m["bus"] = result.get("bus", {})
    if result.get("robot") is not None:
        m["robot"] = result["robot"]  # what configure found: port, baud, servos, wheel boards
    if status:
        m["emulator"] = {"torque_on_at_exit": [k for k, v in status.get("torque_on", {}).items() if v],
                         "robot_time_s": status.get("robot_time_s"), "cycles": status.get("cycles"),
                         "realtime_lag_ms": status.get("realtime_lag_ms"),
                         "max_lag_ms": cfg.emulator.max_lag_ms if not req.lockstep else None,
                         "ended_by_itself": status.get("ended_by_itself"), "errors": status.get("errors", [])}
    return m


def delays_line(delays: dict, rate_hz: float) -> str:
    """What the run's samples were worth when its torques acted, and how to replay that."""
    write, wheels = delays["write"], delays["wheels"]
    line = f"  delays: the servos' state {write:.2f} ms old when its torque acted, the boards' {write + wheels:.2f} ms"
    if playable(delays, rate_hz) is not None:
        line += f"; to replay them: --lockstep --rate {rate_hz:g} --latency-ms 0,{write:.2f},{wheels:.2f}"
    return line


def loop_line(m: dict) -> str:
    loop = m["loop"]
    late = loop["lateness_us"] or {}
    fmt = lambda x: "n/a" if x is None else f"{x:.0f}"  # noqa: E731
    rate = loop["achieved_rate_hz"]
    worst = loop.get("worst_second") or {}
    burst = f" (worst second {worst['missed']} of {worst['deadlines']}, from t = {worst['from_s']:.1f} s)" \
        if worst.get("missed") else ""
    return (f"  loop: {loop['ticks']} ticks at {rate:.1f} Hz, {loop['missed']} missed{burst}, lateness p50/p99/max "
            f"{fmt(late.get('p50'))}/{fmt(late.get('p99'))}/{fmt(late.get('max'))} us,{holds_text(loop.get('holds'))} "
            f"CPU {loop['cpu_percent'] or 0:.0f} %, telemetry dropped {loop['telemetry_dropped']}"
            if rate else "  loop: did not run")


def holds_text(holds: dict | None) -> str:
    """How long the torques were in force, for the loop's line ("" without a measure)."""
    if not holds:
        return ""
    longest = f", the longest {holds['max']:.2f} (to t = {holds['longest_ended_at_s']:.2f} s)" if holds["long"] else ""
    return (f" torques held p50/p99 {holds['p50']:.2f}/{holds['p99']:.2f} periods, {holds['long']} past "
            f"{holds['long_over']:g}{longest},")


def emulator_line(m: dict) -> str | None:
    """How far the emulated robot fell behind, beside the loop's figures (None without one
    in real time): what the host saw of it, and the physics' own lag."""
    emulator = m.get("emulator") or {}
    lag, bound = emulator.get("realtime_lag_ms"), emulator.get("max_lag_ms")
    if not lag or bound is None or lag.get("sample_age_max") is None:
        return None
    from mobets.firmware_mock.clock import MAX_SAMPLE_EXTRAPOLATION_S as moved  # numpy and shared memory: light
    return (f"  emulator: the oldest state a device answered with was {lag['sample_age_max']:.2f} ms behind the "
            f"request (bound {bound:g} ms; a frame up to {1e3 * moved:g} ms old moved on at its rate, "
            f"{lag['samples_caught_up']} samples integrated on from an older one), physics lag p99/max "
            f"{lag['p99']:.2f}/{lag['max']:.2f} ms")
