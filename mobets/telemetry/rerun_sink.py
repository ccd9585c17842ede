"""The Rerun live view and recording: the only module that imports rerun.

One RecordingStream per run, always teed to DIR/run.rrd, and to a viewer if asked. All
rerun calls after construction happen on one worker thread fed by a bounded queue, so
the thread that drains the loop's ring never waits on Rerun: when the worker falls
behind, chunks are dropped and counted, exactly as the ring itself does.

What is drawn comes from telemetry/layout.py (the paper's figures as data) and the robot
from telemetry/robot_geometry.py, so the live view, the report and the model agree.
"""

from __future__ import annotations

import atexit
import os
import queue
import threading
import time
import uuid
from collections.abc import Iterable
from pathlib import Path
from urllib.parse import quote

import numpy as np

from mobets.telemetry.viewer import (
    GRPC_PORT,
    VIEWER_MODES,
    WEB_PORT,
    ViewerSpec,
    free_port,
    has_display,
    quiet_analytics,
    reachable,
    viewer_executable,
)

quiet_analytics()  # before rerun is imported, so nothing of it starts with analytics on
# The SDK logs a lost viewer as ERROR lines of its own; mobets says it once, in its words
# (RUST_LOG set by the user wins).
os.environ.setdefault("RUST_LOG", "off")

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

EXIT_SHUTDOWN_S = 5.0  # what Rerun's flush of every stream gets at interpreter exit


def _bounded_rerun_shutdown() -> None:
    """Rerun's own exit hook flushes every stream without a bound: a viewer that took the
    connection and froze held the process at exit for ever, whichever way out it took
    (a Ctrl-C while the sink opened, logged or closed). Ours gives it EXIT_SHUTDOWN_S on a
    daemon thread; close() has flushed and finished run.rrd by then on every normal path."""
    shutdown = threading.Thread(target=rr.rerun_shutdown, name="mobets-rerun-exit", daemon=True)
    shutdown.start()
    shutdown.join(EXIT_SHUTDOWN_S)


rr.unregister_shutdown()
atexit.register(_bounded_rerun_shutdown)

from mobets.core.config import MobetsConfig  # noqa: E402
from mobets.loop.rows import WIDTH as RING_WIDTH  # noqa: E402
from mobets.core.model import nominal_robot  # noqa: E402
from mobets.core.model.kinematics import Kinematics  # noqa: E402
from mobets.telemetry import layout  # noqa: E402
from mobets.telemetry.robot_geometry import (  # noqa: E402
    decimated,
    live_timeseries,
    rgba8,
    robot_frames,
    robot_shapes,
    tick_numbers,
)
from mobets.timeseries import Timeseries  # noqa: E402

# The worker sends at most this often. A send costs ~100 us of Python per entity (~70 of
# them), whatever the rows: 10 sends a second took ~20 % of a core on the 2-core VM, beside
# the loop and the emulator. A viewer is refreshed 5 times a second; a recording nobody
# watches live needs no hurry at all.
BATCH_S_LIVE = 0.2
BATCH_S_FILE = 1.0
BATCH_MAX_ROWS = 5000
SEND_ROWS = 2000  # rows per send_columns for a whole timeseries
FLUSH_TIMEOUT_S = 10.0
CLOSE_TIMEOUT_S = 30.0  # all of close(): the queue's drain, the flush, the disconnect
TRUTH_COLUMNS = ("theta", "pose", "P_e")  # what only the emulator knows truly; "f" keeps its own entity

# Okabe-Ito colours (colour-blind safe, readable on the viewer's dark background). Rerun
# lines have no dash, so "desired" is a wide translucent band that the actual line rides on.
STYLES: dict[str, tuple[tuple[int, ...], float]] = {
    "desired": ((230, 159, 0, 190), 3.5),
    "actual": ((86, 180, 233, 255), 1.5),
    "error": ((213, 94, 0, 255), 1.5),
    "estimate": ((0, 158, 115, 255), 2.0),
    "truth": ((240, 228, 66, 255), 1.0),
}
_TRAIL = [rr.VisibleTimeRange(tl, start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.cursor_relative())
          for tl in ("tick", "time")]


def _truth_series(s: layout.Series) -> layout.Series:
    return layout.Series(f"{s.label.removesuffix(' actual')} true", s.column, s.index, s.scale, "truth")


def _path_entities(key: str) -> tuple[str, str]:
    return f"paths/{key}/desired", f"paths/{key}/actual"


def build_blueprint() -> rrb.Blueprint:
    """Tabs: the robot in 3D, then one per figure of layout.FIGURES (a grid of plots per
    panel, units in the names), with Fig. 8's paths where the paper has them."""
    def panel_view(panel: layout.Panel) -> rrb.TimeSeriesView:
        entities = [s.entity for s in panel.series]
        entities += [f"truth/{s.entity}" for s in panel.series if s.column in TRUTH_COLUMNS]
        return rrb.TimeSeriesView(name=f"{panel.title} [{panel.unit}]", origin="/", contents=entities,
                                  plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop, visible=True))

    ee = _path_entities("ee")
    robot = rrb.Spatial3DView(name="robot, end-effector path desired and actual [m]", origin="/",
                              contents=["robot/**", *ee],
                              overrides={f"/{e}": rrb.VisibleTimeRanges(_TRAIL) for e in ee})
    paths = rrb.Horizontal(
        rrb.Spatial3DView(name="end-effector path [m]", origin="paths/ee", time_ranges=_TRAIL),
        rrb.Spatial2DView(name="platform path, top view [m]", origin="paths/platform", time_ranges=_TRAIL),
        name=layout.PATH_FIGURE[1])
    tabs: list[rrb.Container | rrb.View] = [robot]
    for fig in layout.FIGURES:
        if fig.name > layout.PATH_FIGURE[0] and paths not in tabs:
            tabs.append(paths)
        tabs.append(rrb.Grid(*(panel_view(p) for p in fig.panels), grid_columns=fig.columns, name=fig.title))
    if paths not in tabs:
        tabs.append(paths)
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), rrb.TimePanel(timeline="time"), auto_views=False)


class RerunTelemetry:
    def __init__(self, out_dir: Path, viewer: ViewerSpec, *, run_name: str, cfg: MobetsConfig, rate_hz: float,
                 queue_chunks: int = 256):
        if viewer.mode not in VIEWER_MODES:
            raise ValueError(f"viewer mode {viewer.mode!r}: expected one of {', '.join(VIEWER_MODES)}")
        self.out_dir, self.viewer, self.rate_hz = Path(out_dir), viewer, float(rate_hz)
        self.rrd = self.out_dir / "run.rrd"
        self.viewer_url: str | None = None
        self.web_viewer_url: str | None = None
        self.viewer_error: str | None = None
        self.dropped_chunks = self.dropped_rows = self.rows_sent = 0
        self.errors: list[str] = []
        self._robot = nominal_robot(cfg)
        self._kin = Kinematics(self._robot)  # the worker's own: pinocchio data is not shared
        self._shapes = robot_shapes(self._robot)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream("mobets", recording_id=uuid.uuid4())
        viewer_sinks = self._viewer_sinks(viewer)
        self._rec.set_sinks(rr.FileSink(self.rrd), *viewer_sinks)
        self.batch_s = BATCH_S_LIVE if viewer_sinks else BATCH_S_FILE
        self._rec.send_recording_name(run_name)
        self._rec.send_blueprint(build_blueprint())
        self._log_static()
        self._queue: queue.Queue = queue.Queue(maxsize=queue_chunks)
        self._closed, self._result = False, None
        self._close_lock = threading.Lock()
        self._worker = threading.Thread(target=self._run, name="mobets-rerun", daemon=True)
        self._worker.start()

    # -- set-up (caller's thread, before the worker exists) ------------------------------------
    def _viewer_sinks(self, viewer: ViewerSpec) -> list:
        """The viewer's sink; a viewer that cannot be had is reported, and the run goes on file-only."""
        try:
            if viewer.mode == "spawn":
                if not has_display():
                    raise RuntimeError("no display to open a viewer on (DISPLAY is not set); "
                                       "use --viewer serve, or none")
                exe = viewer_executable()
                if exe is None:
                    raise FileNotFoundError("no rerun viewer binary (rerun_cli, or rerun on PATH)")
                rr.spawn(port=GRPC_PORT, connect=False, executable_path=exe, hide_welcome_screen=True,
                         recording=self._rec)
                self.viewer_url = f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
                reachable(self.viewer_url)  # a viewer that died at start (no display) is only warned about
                return [rr.GrpcSink(self.viewer_url)]
            if viewer.mode == "connect":
                self.viewer_url = viewer.url or f"rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
                reachable(self.viewer_url)  # else the sink spends 5 s connecting, and 15 s more at close
                return [rr.GrpcSink(self.viewer_url)]
            if viewer.mode == "serve":
                # Both servers listen where the user said, this machine alone by default (an
                # older Rerun listened on every interface unless told).
                port = free_port(GRPC_PORT)
                server = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink  # renamed in 0.47
                sink = server(bind_ip=viewer.bind, port=port)
                self.viewer_url = f"rerun+http://127.0.0.1:{port}/proxy"
                try:  # the web viewer is a small HTTP server in this process: cheap, and nice to have
                    web = free_port(WEB_PORT)
                    rr.serve_web_viewer(bind_ip=viewer.bind, web_port=web, open_browser=False,
                                        connect_to=self.viewer_url)
                    self.web_viewer_url = f"http://127.0.0.1:{web}/?url={quote(self.viewer_url, safe='')}"
                except Exception as e:  # noqa: BLE001 - the gRPC server alone is still a live view
                    self.errors.append(f"web viewer: {type(e).__name__}: {e}")
                return [sink]
        except Exception as e:  # noqa: BLE001 - telemetry must never stop a run
            self.viewer_error = f"{viewer.mode}: {type(e).__name__}: {e}"
        return []

    def _log_static(self) -> None:
        def static(entity: str, *archetypes) -> None:
            for a in archetypes:
                self._rec.log(entity, a, static=True, strict=True)

        def lines(s: layout.Series) -> rr.SeriesLines:
            colour, width = STYLES[s.style]
            return rr.SeriesLines(colors=[colour], widths=[width], names=[s.label])

        for s in layout.all_series():
            static(s.entity, lines(s))
            if s.column in TRUTH_COLUMNS:
                static(f"truth/{s.entity}", lines(_truth_series(s)))
        (ee_d, ee_a), (pf_d, pf_a) = _path_entities("ee"), _path_entities("platform")
        desired, actual = STYLES["desired"][0], STYLES["actual"][0]
        static(ee_d, rr.Points3D.from_fields(colors=[desired], radii=[0.003]))
        static(ee_a, rr.Points3D.from_fields(colors=[actual], radii=[0.002]))
        # 2D views draw y down: mirror the frame, not the data, so that hovering shows the true y
        static(pf_d, rr.Points2D.from_fields(colors=[desired], radii=[0.004]), rr.Transform3D(scale=[1.0, -1.0, 1.0]))
        static(pf_a, rr.Points2D.from_fields(colors=[actual], radii=[0.004]), rr.Transform3D(scale=[1.0, -1.0, 1.0]))
        for origin in ("/", "paths/ee"):  # z up, at the origin of each 3D view
            static(origin, rr.ViewCoordinates.RIGHT_HAND_Z_UP)
        solid = rr.components.FillMode.Solid
        for shape in self._shapes:  # sizes and colours once; the poses come per tick
            c = [rgba8(shape.rgba)]
            if shape.kind == "box":
                arch = rr.Boxes3D.from_fields(half_sizes=[[x / 2 for x in shape.size]], colors=c, fill_mode=solid)
            else:
                r, length = shape.size
                arch = rr.Cylinders3D.from_fields(radii=[r], lengths=[length], colors=c, fill_mode=solid)
            static(f"robot/{shape.link}", arch)
        static("robot/joints", rr.Points3D.from_fields(radii=[0.022, 0.018, 0.018, 0.012],
                                                       colors=[(60, 60, 60)] * 3 + [actual]))

    # -- the caller's side: never a rerun call ----------------------------------------------
    def submit_rows(self, rows: np.ndarray) -> bool:
        """Queue a chunk of ring rows for the worker; False (and counted) if the queue is full."""
        if rows.ndim != 2 or rows.shape[1] != RING_WIDTH:
            raise ValueError(f"ring rows must be (n, {RING_WIDTH}), not {rows.shape}")
        if self._closed:
            self.dropped_chunks, self.dropped_rows = self.dropped_chunks + 1, self.dropped_rows + len(rows)
            return False
        try:
            self._queue.put_nowait(("rows", np.array(rows, dtype=np.float64, copy=True)))
            return True
        except queue.Full:
            self.dropped_chunks, self.dropped_rows = self.dropped_chunks + 1, self.dropped_rows + len(rows)
            return False

    def log_timeseries(self, ts: Timeseries) -> None:
        """A whole run (after the loop: this one waits for room in the queue)."""
        self._put_waiting(("timeseries", ts))

    def log_truth(self, ts: Timeseries) -> None:
        """The emulator's ground truth: f, and the true theta, pose and P_e under truth/."""
        self._put_waiting(("truth", ts))

    def _put_waiting(self, item: tuple) -> None:
        if self._closed:
            raise RuntimeError("RerunTelemetry is closed")
        try:
            self._queue.put(item, timeout=CLOSE_TIMEOUT_S)
        except queue.Full:  # the worker is stuck on a viewer: the recording misses this, the run does not
            self.errors.append(f"{item[0]}: not recorded, the worker was stuck for {CLOSE_TIMEOUT_S:.0f} s")

    def close(self) -> dict:
        with self._close_lock:
            if self._result is not None:
                return self._result
            self._closed = True
            deadline = time.monotonic() + CLOSE_TIMEOUT_S
            while self._worker.is_alive() and time.monotonic() < deadline:  # the stop marker goes last: a drain
                try:
                    self._queue.put(("stop", None), timeout=0.5)
                    break
                except queue.Full:
                    continue
            self._worker.join(max(0.0, deadline - time.monotonic()))
            # A viewer that took the connection and then stopped answering (frozen, or
            # stopped) would hold flush and disconnect for ever: they get the time that is
            # left, on a thread of their own, and the run goes on without them.
            finisher = threading.Thread(target=self._finish, name="mobets-rerun-close", daemon=True)
            finisher.start()
            finisher.join(max(1.0, deadline - time.monotonic()))
            if self._worker.is_alive() or finisher.is_alive():
                self.viewer_error = self.viewer_error or (
                    f"the viewer did not take the data within {CLOSE_TIMEOUT_S:.0f} s; gave up on it "
                    f"({self.rrd} may lack its last rows)")
            extra = {"viewer_url": self.viewer_url, "viewer_error": self.viewer_error, "errors": list(self.errors)}
            self._result = {"rrd": str(self.rrd), "rows_sent": self.rows_sent, "dropped_chunks": self.dropped_chunks,
                            "dropped_rows": self.dropped_rows, "viewer": self.viewer.mode,
                            **{k: v for k, v in extra.items() if v}}
            return self._result

    def _finish(self) -> None:
        try:
            self._rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001 - a viewer that is not there is not an error of the run
            self.viewer_error = self.viewer_error or f"{type(e).__name__}: {e}"
        try:
            self._rec.disconnect()  # finishes run.rrd (its footer) whatever the viewer did
        except Exception as e:  # noqa: BLE001
            self.viewer_error = self.viewer_error or f"{type(e).__name__}: {e}"

    # -- the worker: every rerun call from here on ----------------------------------------------
    def _run(self) -> None:
        pending: list[np.ndarray] = []
        deadline = 0.0
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, deadline - time.monotonic()) if pending else None)
            except queue.Empty:
                item = None
            if item is not None and item[0] == "rows":
                if not pending:
                    deadline = time.monotonic() + self.batch_s
                pending.append(item[1])
                if sum(len(p) for p in pending) < BATCH_MAX_ROWS:
                    continue
            if pending:  # on time, on size, or before anything else (it keeps the order)
                batch, pending = np.concatenate(pending), []
                self._guarded(self._send_live, batch)
            if item is None or item[0] == "rows":
                continue
            kind, payload = item
            if kind == "stop":
                return
            self._guarded(self._send_whole, payload, kind == "truth")

    def _guarded(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - one bad batch must not end the live view
            if len(self.errors) < 10:
                self.errors.append(f"{type(e).__name__}: {e}")

    def _send_live(self, rows: np.ndarray) -> None:
        if len(rows):
            self._send(live_timeseries(rows, self._kin), layout.all_series(), shapes=True)
            self.rows_sent += len(rows)

    def _send_whole(self, ts: Timeseries, truth: bool) -> None:
        if truth:
            series = [s for s in layout.all_series() if s.column == "f"]
            truth_series = [s for s in layout.all_series() if s.column in TRUTH_COLUMNS]
        else:
            series, truth_series = layout.all_series(), []
        for a in range(0, ts.rows, SEND_ROWS):
            part = Timeseries(ts.time[a:a + SEND_ROWS], {k: v[a:a + SEND_ROWS] for k, v in ts.columns.items()},
                              rows=min(SEND_ROWS, ts.rows - a))
            self._send(part, series, shapes=not truth, prefix_series=truth_series)
            if not truth:
                self.rows_sent += part.rows

    def _send(self, ts: Timeseries, series: Iterable[layout.Series], *, shapes: bool,
              prefix_series: Iterable[layout.Series] = ()) -> None:
        t = ts.time
        ticks = tick_numbers(t, self.rate_hz)
        cols = {k: ts[k] for k in ts.columns if k in layout.ELEMENTS}
        if all(k in cols for k in ("P_d", "P_e", "pose_d", "pose", "theta_d", "theta")):
            cols.update(layout.derived_columns(ts))
        index = self._index(ticks, t, np.ones(len(t), dtype=bool))
        for s, entity in [(s, s.entity) for s in series] + [(s, f"truth/{s.entity}") for s in prefix_series]:
            if s.column not in cols:
                continue
            v = cols[s.column][:, s.index] * s.scale
            ok = np.isfinite(v)  # NaN means "not known here" (no ESO, no truth, no loop): leave a gap
            if ok.any():
                self._rec.send_columns(entity, index if ok.all() else self._index(ticks, t, ok),
                                       rr.Scalars.columns(scalars=v[ok]), strict=True)
        if shapes:
            self._send_paths(cols, ticks, t)
            self._send_robot(cols, ticks, t)

    @staticmethod
    def _index(ticks: np.ndarray, t: np.ndarray, mask: np.ndarray) -> list:
        return [rr.TimeColumn("tick", sequence=ticks[mask]), rr.TimeColumn("time", duration=t[mask])]

    def _send_paths(self, cols: dict[str, np.ndarray], ticks: np.ndarray, t: np.ndarray) -> None:
        for key, (col_d, col, elements) in layout.PATHS.items():
            for entity, name in zip(_path_entities(key), (col_d, col)):
                if name not in cols:
                    continue
                p = cols[name][:, elements]
                ok = np.isfinite(p).all(axis=1)
                if ok.any():
                    kind = rr.Points3D if key == "ee" else rr.Points2D
                    self._rec.send_columns(entity, self._index(ticks, t, ok), kind.columns(positions=p[ok]),
                                           strict=True)

    def _send_robot(self, cols: dict[str, np.ndarray], ticks: np.ndarray, t: np.ndarray) -> None:
        if "pose" not in cols or "theta" not in cols:
            return
        pose, theta = cols["pose"], cols["theta"]
        m = decimated(ticks, self.rate_hz) & np.isfinite(pose).all(axis=1) & np.isfinite(theta).all(axis=1)
        if not m.any():
            return
        frames = robot_frames(self._robot, pose[m], theta[m])
        index = self._index(ticks, t, m)
        for j, shape in enumerate(self._shapes):
            kind = rr.Boxes3D if shape.kind == "box" else rr.Cylinders3D
            self._rec.send_columns(f"robot/{shape.link}", index,
                                   kind.columns(centers=frames.centres[:, j], quaternions=frames.quaternions[:, j]),
                                   strict=True)
        points = np.concatenate([frames.joints, frames.ee[:, None, :]], axis=1)  # (n, 4, 3)
        self._rec.send_columns("robot/joints", index,
                               rr.Points3D.columns(positions=points.reshape(-1, 3)).partition([4] * len(points)),
                               strict=True)
