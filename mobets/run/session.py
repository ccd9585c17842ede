"""One `mobets run` from start to files: RunSession.

    code = RunSession(cfg, req).run()   # start(), drain(), finish(): the exit code

start() brings up the emulator (with --emulate), the telemetry ring and the live view,
then the loop's own process; drain() takes the loop's rows and messages until it ends,
with SIGINT and SIGTERM forwarded to it (mobets.signals); finish() merges the ground
truth, computes the metrics and writes them with the timeseries, closes the recording,
and chooses the exit code from the outcome's type (mobets.exits), never from its text.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.emulator_watch import EmulatorWatch, lag_over_control
from mobets.exits import Exit, exit_for
from mobets.loop.cpu import CpuWindow
from mobets.loop.failure import LoopFailure
from mobets.loop.monitor import LoopMonitor
from mobets.loop.process import LoopHandle, start_loop
from mobets.loop.spec import LoopSpec
from mobets.loop.rows import WIDTH, columns
from mobets import log
from mobets.outputs import prepare_out_dir, write_metrics, write_run
from mobets.provenance import add_devices, write_provenance
from mobets.report.run_figures import Figures, draw_run_figures
from mobets.run.deadlines import hold_summary, judge_deadlines, worst_window
from mobets.run.drain import Drain
from mobets.run.emulator_process import EmulatorProcess, links, truth_of
from mobets.run.lockstep_twin import TWIN_DIR, against_line, compare, off_reason, playable, run_twin, unplayable
from mobets.run.partial import PartialRun
from mobets.run.request import RunRequest
from mobets.run.results import delays_line, emulator_line, header, loop_line, metrics, timeseries
from mobets.signals import forwarded_to, sigterm_as_interrupt
from mobets.summary import summary_table
from mobets.telemetry.live import OpeningTelemetry, close_into, close_telemetry, hold_serving, open_telemetry
from mobets.telemetry.ring import TelemetryRing
from mobets.timeseries import Timeseries

# A run that ran but did not work says why in one line, under its kind.
ERROR_LABELS = {Exit.EMULATOR_LAG: "emulator lag", Exit.SAFE_STOP: "safe stop", Exit.OVERRUN: "overrun",
                Exit.OFF_LOCKSTEP: "off lock-step"}
RING_SECONDS = 2.0  # the consumer may fall this far behind before the loop drops rows
TELEMETRY_NICE = 10


def run(cfg: MobetsConfig, req: RunRequest) -> int:
    return RunSession(cfg, req).run()


class RunSession:
    def __init__(self, cfg: MobetsConfig, req: RunRequest):
        self.cfg, self.req = cfg, req
        self.emulator: EmulatorProcess | None = None
        self.watch: EmulatorWatch | None = None
        self.status: dict = {}  # the emulator's last word: torque states, robot time, lag
        self.dropped = 0
        self.ring: TelemetryRing | None = None
        self.loop: LoopHandle | None = None
        self.opening: OpeningTelemetry | None = None  # the recording, until the drain has ended
        self.telemetry = None  # the recording, opened

    def run(self) -> int:
        self.start()
        self.drain()
        return self.finish()

    # -- start -------------------------------------------------------------------------------
    def start(self) -> None:
        """The emulator, the loop's process and the recording start side by side (each is
        seconds of imports and set-up, and there are two cores); the loop opens its links
        once the emulator has said its ports."""
        cfg, req = self.cfg, self.req
        prepare_out_dir(req.out_dir)
        if req.emulation is not None:
            self.emulator = EmulatorProcess(req.emulation, req.duration_s, req.out_dir)
        try:
            robot_links = links(req, None) if self.emulator is None else None  # a bad --can says so at once
            self.ring = TelemetryRing.create(max(256, int(RING_SECONDS * req.rate_hz)), WIDTH)
            spec = LoopSpec(cfg, req.controller, req.duration_s, req.rate_hz, req.lockstep,
                            self.ring.name, self.ring.capacity, delays_s=req.delays_s)
            self.loop = start_loop(spec)
            # Its threads step back (nice): they feed a recording, while the loop waits on
            # the emulator's replies, and on a small machine they share the cores.
            run_name = f"{'emulate' if req.emulate else 'robot'} {req.controller}"
            self.opening = OpeningTelemetry(lambda: open_telemetry(req.out_dir, req.viewer, run_name=run_name, cfg=cfg,
                                                                   rate_hz=req.rate_hz, nice=TELEMETRY_NICE))
            robot_links = robot_links or links(req, self.emulator)
        except BaseException:
            self._abandon_start()
            raise
        if not req.lockstep:
            # Real time: Rerun's import and set-up (a second of CPU) must not share the cores
            # with the first periods of control, where the emulator's lag is judged.
            self.opening.wait()
        self.loop.connect(robot_links)
        write_provenance(req.out_dir, cfg, req.scenario, {"dynamixel": robot_links.dynamixel_url,
                                                          "can": f"{robot_links.can_interface}:{robot_links.can_channel}"})
        self._prepare_drain()

    def _abandon_start(self) -> None:
        """Undo a start that failed half-way: the loop told there is nothing to connect
        to, the emulator stopped, the ring and recording closed."""
        loop = self.loop
        if loop is not None:
            loop.connect(None)
            loop.proc.join(5.0)
            if loop.proc.is_alive():
                loop.proc.kill()
        if self.emulator is not None:
            self.emulator.stop()
        if self.ring is not None:
            self.ring.close()
        if self.opening is not None:
            close_telemetry(self.opening.result())

    def _prepare_drain(self) -> None:
        cfg, req, emulator = self.cfg, self.req, self.emulator
        if emulator is not None and emulator.clock is not None:
            self.watch = EmulatorWatch(emulator.clock, cfg.emulator.max_lag_ms)
        self.cpu = CpuWindow({"loop": self.loop.proc.pid, "emulator": emulator.proc.pid if emulator else None,
                              "wheels": emulator.wheels_pid if emulator else None,
                              "physics": emulator.physics_pid if emulator else None, "parent": os.getpid()})
        self.tty = sys.stderr.isatty()  # the progress line's terminal
        n = int(math.floor(req.duration_s * req.rate_hz + 1e-9)) + 1
        self.partial = PartialRun(req.out_dir, header(req, "running", "the run has not ended", Exit.FAILURE), cfg)
        self._drain = Drain(self.ring, self.loop, self.opening, LoopMonitor(req.rate_hz, n), self.watch,
                            self.cpu, self.tty, self.partial)

    # -- drain -------------------------------------------------------------------------------
    def drain(self) -> None:
        """Until the loop ends; then the ring, the emulator and the watch are closed,
        whatever happened meanwhile."""
        try:
            with forwarded_to(self.loop.proc):
                self._drain.run()
            self.dropped = self.ring.dropped
        finally:
            self.ring.close()
            self.status = self.emulator.stop() if self.emulator is not None else {}
            self.telemetry = self.opening.result()
            for line in self.status.get("errors", []):
                log.get().error(line.removeprefix("mobets emulate: error: "), extra={"label": "the emulator's error"})
            ended = self.status.get("ended_by_itself")
            if ended is not None:
                log.get().error(f"the emulator had exited (code {ended['exit_code']}) before the run ended: "
                                f"{ended['last_line'] or 'it said nothing'}")
            if self.watch is not None:
                self.watch.close()
        if self.tty and not log.quiet():
            sys.stderr.write("\n")

    # -- finish ------------------------------------------------------------------------------
    def finish(self) -> int:
        written = False
        try:
            code = self._finish()
            # the run's own files are in place of the partial ones, unless the loop's process
            # died: then its ticks are only there
            written = self._drain.result is not None or not len(self._drain.rows)
            return code
        finally:
            self.partial.close(done=written)

    def _finish(self) -> int:
        drain = self._drain
        if drain.result is None:
            failure = drain.error or LoopFailure("loop_ended", "LoopProcessEnded",
                                                 "the control loop's process ended without a result")
            return self._failed(failure)
        rows = drain.rows
        truth = truth_of(self.emulator) if self.emulator is not None else None
        lag = self.status.get("realtime_lag_ms")
        if lag is not None and len(rows):
            self.status["realtime_lag_ms"] = lag = lag_over_control(lag, truth, float(rows[0, 1]),
                                                                    float(rows[-1, 1]) + 1.0 / self.req.rate_hz)
        worst = self._worst_second(rows)
        result = judge_deadlines(self._judge_lag(drain.result, lag), self.cfg.loop, self.req.lockstep, worst)
        return self._write(result, rows, truth, worst)

    def _worst_second(self, rows: np.ndarray) -> dict | None:
        """Over every tick, the approach's too (the total counts them); lock-step has no deadlines."""
        if self.req.lockstep or not len(rows):
            return None
        c = columns(rows)
        return worst_window(c["t"][:, 0], c["skipped"][:, 0], 1.0 / self.req.rate_hz)

    def _holds(self, rows: np.ndarray) -> dict | None:
        """How long the torques were in force; lock-step holds each its deadlines exactly."""
        if self.req.lockstep or not len(rows):
            return None
        c = columns(rows)
        return hold_summary(c["t"][:, 0], c["hold"][:, 0])

    def _judge_lag(self, result: dict, lag: dict | None) -> dict:
        """An emulator that fell behind the wall clock voids the run's real-time result: it
        ends as "emulator_lag" (unless a person interrupted it), whatever the loop saw."""
        watch = self.watch
        if watch is None or result["exit"] == "interrupted":
            return result
        if result["exit"] != "stopped" and not watch.exceeded(lag):  # "stopped": the watch asked it to
            return result
        return {**result, "exit": "emulator_lag", "exit_reason": watch.message(lag)}

    def _failed(self, failure: LoopFailure) -> int:
        """The loop's process gave no result (it could not start, or it died): the reason on
        stderr and in metrics.json (no tick ran), and the exit code its type chose."""
        close_telemetry(self.telemetry)
        log.get().error(failure.line)
        write_metrics(self.req.out_dir, {**header(self.req, failure.outcome, failure.line, failure.exit_code),
                                         "loop": {"ticks": 0}})
        return failure.exit_code

    def _write(self, result: dict, rows: np.ndarray, truth: dict | None, worst_second: dict | None) -> int:
        """The run's files, its summary at the terminal, the recording closed; the exit code."""
        from mobets.core.model import nominal_robot  # pinocchio: not before the emulator and the loop are started
        from mobets.core.model.kinematics import Kinematics

        cfg, req = self.cfg, self.req
        kin = Kinematics(nominal_robot(cfg))
        ts = timeseries(rows, truth, req.lockstep, kin) if len(rows) else None
        on_path = rows[:, 0] >= 0  # ticks before 0 drove the robot to the path's start
        ts_path = timeseries(rows[on_path], truth, req.lockstep, kin) if on_path.any() else None
        m = metrics(cfg, req, result, ts_path, truth, self.dropped, self.status)
        m["loop"]["approach_s"] = float(-rows[0, 0]) if len(rows) and rows[0, 0] < 0 else 0.0
        m["loop"]["worst_second"] = worst_second
        m["loop"]["holds"] = self._holds(rows)
        m["cpu_percent_by_process"] = self.cpu.percent()
        # The run's files first: nothing the viewer does afterwards can lose them.
        if ts is not None:
            write_run(req.out_dir, m, ts)
        else:
            write_metrics(req.out_dir, m)
        add_devices(req.out_dir, m.get("robot"))
        self._report(m, result)
        figures = None
        try:
            if self.req.against_lockstep and result["exit"] == "completed" and "tracking" in m:
                result = self._against_lockstep(m, result)
            figures = self._figures(m, result, drawn=ts is not None)
        finally:  # whatever the twin did, the recording is closed
            self._close_recording(m, ts if truth is not None else None,
                                  hold=result["exit"] != "interrupted" and not (figures and figures.interrupted))
        code = exit_for(result["exit"])
        if (kind := ERROR_LABELS.get(code)) is not None:
            log.get().error(result["exit_reason"], extra={"label": kind})
        return code

    def _against_lockstep(self, m: dict, result: dict) -> dict:
        """The run once more in lock-step, with the delays this one measured; the
        comparison in metrics.json and at the terminal, and the result ended off
        lock-step when real time tracked worse (run/lockstep_twin.py). Interrupted, the
        run ends as interrupted (exit 130), its files and the twin's written."""
        delays = m["loop"].get("delays_ms")
        latency = playable(delays, self.req.rate_hz)
        if latency is None:
            comparison = unplayable(delays, self.req.rate_hz, self.cfg.loop)
        else:
            log.get().info(f"the same run in lock-step, to judge this one by (--latency-ms "
                           f"{','.join(f'{x:.2f}' for x in latency)})")
            try:
                with sigterm_as_interrupt():  # the twin ends as an interrupted run, and this one goes on to its files
                    twin = run_twin(self.req, latency)
            except KeyboardInterrupt:
                twin = {"exit": "interrupted", "exit_reason": "the lock-step twin was interrupted"}
                result = {**result, "exit": "interrupted", "exit_reason": "interrupted while its lock-step twin ran"}
            comparison = compare(m, twin, self.cfg.loop, latency)
        m["against_lockstep"] = comparison
        print(against_line(comparison))
        if comparison["verdict"] == "no_twin":
            log.get().warning(f"no lock-step judgement of this run: {comparison['reason']}")
        elif comparison["verdict"] == "off" and result["exit"] == "completed":
            result = {**result, "exit": "off_lockstep", "exit_reason": off_reason(comparison)}
        m.update(exit=result["exit"], exit_reason=result["exit_reason"], exit_code=int(exit_for(result["exit"])))
        write_metrics(self.req.out_dir, m)
        return result

    def _figures(self, m: dict, result: dict, drawn: bool) -> Figures | None:
        """The run's figures, its lock-step twin's overlaid when there is one; none for a run
        a person interrupted (they want out: `mobets report` draws them from the files)."""
        if not (self.req.figures and drawn) or result["exit"] == "interrupted":
            return None
        twin = m.get("against_lockstep") or {}
        return draw_run_figures(self.req.out_dir, [self.req.out_dir / TWIN_DIR]
                                if twin.get("verdict") in ("within", "off") else [])

    def _report(self, m: dict, result: dict) -> None:
        if "tracking" in m:
            print(summary_table(m, self.req.out_dir))
        print(loop_line(m))
        if (line := emulator_line(m)) is not None:
            print(line)
        if not self.req.lockstep and m["loop"].get("delays_ms"):
            print(delays_line(m["loop"]["delays_ms"], self.req.rate_hz))
        # A motor that could not be switched off is for the terminal too, not only the file.
        for e in result.get("deactivate_errors", []):
            log.get().warning(f"switching the motors off: {e}")

    def _close_recording(self, m: dict, truth_ts: Timeseries | None, hold: bool = True) -> None:
        """hold=False: no serving on after the run (a person already interrupted it)."""
        telemetry, out_dir = self.telemetry, self.req.out_dir
        try:
            with sigterm_as_interrupt():  # the loop's forwarding is over
                if telemetry is not None and truth_ts is not None:
                    telemetry.log_truth(truth_ts)  # what the live stream could not know: the true state and f
                if hold:
                    hold_serving(telemetry)
        except KeyboardInterrupt:
            pass  # the run is written; only the recording's last part is at stake, and close() is next
        try:
            with sigterm_as_interrupt():
                close_into(telemetry, m, lambda record: write_metrics(out_dir, record))
        except KeyboardInterrupt:
            pass  # a second Ctrl-C while a viewer held up the close: the files are whole
