"""`mobets run`: the control loop on the emulator or on the robot, and what it leaves.

The parent process starts the emulator (with --emulate) and the loop's own process,
drains the telemetry ring while the loop runs, shows a progress line at a terminal, and
at the end merges the emulator's ground truth, computes the metrics and writes them.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mobets.core.config import ConfigError, MobetsConfig
from mobets.emulation import EmulationRequest
from mobets.emulator_watch import EmulatorWatch, lag_over_control
from mobets.exits import Exit
from mobets.firmware_mock.links import XbeeLinkConfig
from mobets.loop.cpu import CpuWindow
from mobets.loop.failure import LoopFailure
from mobets.loop.monitor import LoopMonitor
from mobets.loop.process import LoopSpec, start_loop
from mobets.loop.rows import WIDTH, columns, loop_health
from mobets.metrics import run_metrics
from mobets.core.model import nominal_robot
from mobets.core.model.kinematics import Kinematics
from mobets.outputs import prepare_out_dir, write_metrics, write_run
from mobets.run_drain import Drain
from mobets.summary import summary_table
from mobets.telemetry.live import (
    close_into,
    close_telemetry,
    hold_serving,
    open_telemetry,
)
from mobets.telemetry.ring import TelemetryRing
from mobets.telemetry.viewer import ViewerSpec
from mobets.timeseries import Timeseries

EXIT_SAFE_STOP, EXIT_LOOP_ERROR, EXIT_EMULATOR_LAG = Exit.SAFE_STOP, Exit.LOOP_ERROR, Exit.EMULATOR_LAG
RING_SECONDS = 2.0  # the consumer may fall this far behind before the loop drops rows


# One Sync Read takes ~32-37 ms over the emulated Zigbee link (6 ms each way plus 35 kbps:
# docs/performance-notes.md §2): at 30 Hz 12 % of the deadlines went, at 25 Hz none.
XBEE_RATE_HZ = 25.0


def default_rate(cfg: MobetsConfig, link: str) -> float:
    """loop.rate_hz on a serial bus; over XBee what the radio link can carry."""
    return min(cfg.loop.rate_hz, XBEE_RATE_HZ) if link == "xbee" else cfg.loop.rate_hz


TELEMETRY_NICE = 10


@dataclass(frozen=True)
class RunRequest:
    controller: str
    duration_s: float
    rate_hz: float
    out_dir: Path
    port: str | None = None  # on the robot: the servos' port
    can: str | None = None  # on the robot: "interface:channel"
    emulation: EmulationRequest | None = None  # --emulate: what the emulator is asked for, whole
    scenario_name: str | None = None
    viewer: ViewerSpec = ViewerSpec("none")

    @property
    def emulate(self) -> bool:
        return self.emulation is not None

    @property
    def lockstep(self) -> bool:
        return self.emulation is not None and self.emulation.lockstep

    @property
    def delays_s(self) -> tuple[float, float, float]:
        """(servos' read, write, wheels' read) in s: zero unless --latency-ms gave them."""
        return self.emulation.delays_s if self.emulation is not None else (0.0, 0.0, 0.0)


class EmulatorProcess:
    """`mobets emulate` as a child process, for --emulate."""

    def __init__(self, emulation: EmulationRequest, duration_s: float, out_dir: Path):
        exe = Path(sys.executable).parent / "mobets"
        self.truth = out_dir / "truth.csv"
        self.status = out_dir / "emulator_status.json"
        self.duration_s = duration_s
        args = [str(exe), "emulate", "--print-ports", "--truth", str(self.truth), "--status", str(self.status),
                *emulation.argv()]
        # Its own session: a Ctrl-C at the terminal must reach the loop first, and the
        # emulator only when the loop has turned every motor off.
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read().strip().splitlines()
            # its own line already says "mobets: error: "; main() says it once more
            raise ConfigError(err[-1].removeprefix("mobets: error: ") if err else "the emulator did not start")
        self.ports = json.loads(line)
        self.clock: str | None = self.ports.get("clock")  # real time: its physics' ClockBlock
        self.physics_pid: int | None = self.ports.get("physics_pid")
        self.wheels_pid: int | None = self.ports.get("wheels_pid")  # real time: the wheel boards' process

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            # it writes the ground truth's CSV as it stops: ~15 ms per second of robot time
            self.proc.wait(timeout=10 + 0.03 * self.duration_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        return json.loads(self.status.read_text()) if self.status.exists() else {}


def _interrupt_forwarder(loop_proc, flag: dict):
    def handler(signum, frame):
        flag["signal"] = signum
        if loop_proc.is_alive():
            loop_proc.terminate()  # SIGTERM: the loop treats it as Ctrl-C and deactivates
    return handler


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


def _timeseries(rows: np.ndarray, truth: dict | None, lockstep: bool, kin: Kinematics) -> Timeseries:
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


# The largest packet of a cycle over the radio: the three servos' statuses to a Sync Read.
XBEE_CYCLE_PACKET_BYTES = 3 * (11 + 10)


def _links(req: RunRequest, emulator: EmulatorProcess | None) -> tuple[str, str, str]:
    """(the servos' port, the CAN interface, its channel)."""
    if emulator is not None:
        dxl = emulator.ports["dynamixel"]
        if req.emulation.link == "xbee":
            # The host opens the emulated radio as it would a real one in transparent mode,
            # with the emulated link's own latency for its timeouts: over a radio a reply
            # takes ~20 ms, where the plain pty's timing would give up after ~4.
            one_way_ms = 1e3 * XbeeLinkConfig().one_way_s(XBEE_CYCLE_PACKET_BYTES)
            dxl = f"xbee://{dxl}?mode=transparent&latency_ms={one_way_ms:.1f}"
        return dxl, "slcan", emulator.ports["can"]
    can_if, _, can_ch = (req.can or "").partition(":")
    if not can_ch:
        raise ConfigError(f"--can {req.can!r}: give INTERFACE:CHANNEL, for example slcan:/dev/ttyACM0 or socketcan:can0")
    return req.port, can_if, can_ch


def run(cfg: MobetsConfig, req: RunRequest) -> int:
    prepare_out_dir(req.out_dir)
    emulator = EmulatorProcess(req.emulation, req.duration_s, req.out_dir) if req.emulation is not None else None
    dxl_url, can_if, can_ch = _links(req, emulator)
    n = int(math.floor(req.duration_s * req.rate_hz + 1e-9)) + 1
    ring = TelemetryRing.create(max(256, int(RING_SECONDS * req.rate_hz)), WIDTH)
    spec = LoopSpec(cfg, req.controller, req.duration_s, req.rate_hz, dxl_url, can_if, can_ch, req.lockstep,
                    ring.name, ring.capacity, delays_s=req.delays_s)
    # Before the loop, so that opening a viewer (seconds, for a spawn) never holds up the
    # ring's drain. Its threads step back (nice): they feed a recording, while the loop
    # waits on the emulator's replies, and on a small machine they share the cores.
    telemetry = open_telemetry(req.out_dir, req.viewer, run_name=f"{'emulate' if req.emulate else 'robot'} "
                               f"{req.controller}", cfg=cfg, rate_hz=req.rate_hz, nice=TELEMETRY_NICE)
    flag: dict = {}
    loop = start_loop(spec)
    watch = EmulatorWatch(emulator.clock, cfg.emulator.max_lag_ms) \
        if emulator is not None and emulator.clock is not None else None
    cpu = CpuWindow({"loop": loop.proc.pid, "emulator": emulator.proc.pid if emulator else None,
                     "wheels": emulator.wheels_pid if emulator else None,
                     "physics": emulator.physics_pid if emulator else None, "parent": os.getpid()})
    tty = sys.stdout.isatty()
    drain = Drain(ring, loop, telemetry, LoopMonitor(req.rate_hz, n), watch, cpu, tty)
    old = {s: signal.signal(s, _interrupt_forwarder(loop.proc, flag)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        drain.run()
        dropped = ring.dropped
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        ring.close()
        status = emulator.stop() if emulator is not None else {}
        if watch is not None:
            watch.close()
    if tty:
        sys.stdout.write("\n")
    if drain.error is not None and drain.result is None:
        return _loop_failed(req, telemetry, drain.error)
    if drain.result is None:
        close_telemetry(telemetry)
        print("mobets: error: the control loop's process ended without a result", file=sys.stderr)
        return EXIT_LOOP_ERROR
    rows = drain.rows
    truth = _read_truth(emulator) if emulator is not None else None
    if status.get("realtime_lag_ms") is not None and len(rows):
        status["realtime_lag_ms"] = lag_over_control(status["realtime_lag_ms"], truth, float(rows[0, 1]),
                                                     float(rows[-1, 1]) + 1.0 / req.rate_hz)
    result = _judge_lag(drain.result, watch, status.get("realtime_lag_ms"))
    return _finish(cfg, req, result, rows, truth, telemetry, status, dropped, cpu.percent())


def _judge_lag(result: dict, watch: EmulatorWatch | None, lag: dict | None) -> dict:
    """An emulator that fell behind the wall clock voids the run's real-time result: it
    ends as "emulator_lag" (unless a person interrupted it), whatever the loop saw."""
    if watch is None or result["exit"] == "interrupted":
        return result
    if result["exit"] != "stopped" and not watch.exceeded(lag):  # "stopped": the watch asked it to
        return result
    return {**result, "exit": "emulator_lag", "exit_reason": watch.message(lag)}


def _loop_failed(req: RunRequest, telemetry, failure: LoopFailure) -> int:
    """The loop's process could not start: the reason on stderr and in metrics.json (no
    tick ran, no motor was enabled), and the exit code its type chose."""
    close_telemetry(telemetry)
    print(f"mobets: error: {failure.line}", file=sys.stderr)
    (req.out_dir / "metrics.json").write_text(json.dumps({
        "controller": req.controller, "mode": "emulate" if req.emulate else "robot",
        "rate_hz": float(req.rate_hz), "duration_s": float(req.duration_s), "exit": failure.outcome,
        "exit_reason": failure.line, "exit_code": int(failure.exit_code), "loop": {"ticks": 0}}, indent=2) + "\n")
    return failure.exit_code


def _finish(cfg: MobetsConfig, req: RunRequest, result: dict, rows: np.ndarray, truth: dict | None,
            telemetry, status: dict, dropped: int, cpu: dict) -> int:
    """The run's files, its summary at the terminal, the recording closed; the exit code."""
    kin = Kinematics(nominal_robot(cfg))
    ts = _timeseries(rows, truth, req.lockstep, kin) if len(rows) else None
    on_path = rows[:, 0] >= 0  # ticks before 0 drove the robot to the path's start
    ts_path = _timeseries(rows[on_path], truth, req.lockstep, kin) if on_path.any() else None
    metrics = _metrics(cfg, req, result, ts_path, truth, dropped, status)
    metrics["loop"]["approach_s"] = float(-rows[0, 0]) if len(rows) and rows[0, 0] < 0 else 0.0
    metrics["cpu_percent_by_process"] = cpu
    # The run's files first: nothing the viewer does afterwards can lose them.
    if ts is not None:
        write_run(req.out_dir, metrics, ts)
    else:
        write_metrics(req.out_dir, metrics)
    if "tracking" in metrics:
        print(summary_table(metrics, req.out_dir))
    print(_loop_line(metrics))
    if not req.lockstep and metrics["loop"].get("delays_ms"):
        print(_delays_line(metrics["loop"]["delays_ms"], req.rate_hz))
    # A motor that could not be switched off is for the terminal too, not only the file.
    for e in result.get("deactivate_errors", []):
        print(f"mobets: warning: switching the motors off: {e}", file=sys.stderr)
    _close_recording(telemetry, metrics, ts if truth is not None else None, req.out_dir)
    if result["exit"] == "emulator_lag":
        print(f"mobets: emulator lag: {result['exit_reason']}", file=sys.stderr)
        return EXIT_EMULATOR_LAG
    if result["exit"] == "safe_stop":
        print(f"mobets: safe stop: {result['exit_reason']}", file=sys.stderr)
        return EXIT_SAFE_STOP
    return 130 if result["exit"] == "interrupted" else 0


def _close_recording(telemetry, metrics: dict, truth_ts: Timeseries | None, out_dir: Path) -> None:
    previous = signal.signal(signal.SIGTERM, _interrupt)  # the loop's forwarding is over
    try:
        if telemetry is not None and truth_ts is not None:
            telemetry.log_truth(truth_ts)  # what the live stream could not know: the true state and f
        hold_serving(telemetry)
    except KeyboardInterrupt:
        pass  # the run is written; only the recording's last part is at stake, and close() is next
    finally:
        try:
            close_into(telemetry, metrics, lambda m: write_metrics(out_dir, m))
        except KeyboardInterrupt:
            pass  # a second Ctrl-C while a viewer held up the close: the files are whole
        signal.signal(signal.SIGTERM, previous)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _read_truth(emulator: EmulatorProcess) -> dict | None:
    from mobets.firmware_mock.truth import read_truth

    return read_truth(emulator.truth) if emulator.truth.exists() and emulator.truth.stat().st_size else None


def _metrics(cfg: MobetsConfig, req: RunRequest, result: dict, ts: Timeseries | None, truth: dict | None,
             dropped: int, status: dict) -> dict:
    ticks = result.get("ticks", 0)
    m = {
        "controller": req.controller,
        "mode": "emulate" if req.emulate else "robot",
        "rate_hz": float(req.rate_hz),
        "duration_s": float(req.duration_s),
        "exit": result["exit"],
        "exit_reason": result["exit_reason"],
        "scenario": req.scenario_name if req.emulate else "the robot",
        "lockstep": req.lockstep,
        "boundary_layer": cfg.controller.boundary_layer,
        "discretization": cfg.controller.discretization,
    }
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
    if status:
        m["emulator"] = {"torque_on_at_exit": [k for k, v in status.get("torque_on", {}).items() if v],
                         "robot_time_s": status.get("robot_time_s"), "cycles": status.get("cycles"),
                         "realtime_lag_ms": status.get("realtime_lag_ms"),
                         "max_lag_ms": cfg.emulator.max_lag_ms if not req.lockstep else None}
    return m


def _delays_line(delays: dict, rate_hz: float) -> str:
    """What the run's samples were worth when its torques acted, and how to replay that."""
    write, wheels = delays["write"], delays["wheels"]
    line = f"  delays: the servos' state {write:.2f} ms old when its torque acted, the boards' {write + wheels:.2f} ms"
    if max(write, wheels) < 1e3 / rate_hz:  # lock-step plays delays within a period
        line += f"; to replay them: --lockstep --rate {rate_hz:g} --latency-ms 0,{write:.2f},{wheels:.2f}"
    return line


def _loop_line(m: dict) -> str:
    loop = m["loop"]
    late = loop["lateness_us"] or {}
    fmt = lambda x: "n/a" if x is None else f"{x:.0f}"  # noqa: E731
    rate = loop["achieved_rate_hz"]
    return (f"  loop: {loop['ticks']} ticks at {rate:.1f} Hz, {loop['missed']} missed, lateness p50/p99/max "
            f"{fmt(late.get('p50'))}/{fmt(late.get('p99'))}/{fmt(late.get('max'))} us, "
            f"CPU {loop['cpu_percent'] or 0:.0f} %, telemetry dropped {loop['telemetry_dropped']}"
            if rate else "  loop: did not run")
