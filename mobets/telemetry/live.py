"""Opening a run's Rerun telemetry from a command, so that a viewer never stops a run.

The SDK is imported here, on first use, not when the command line starts: `--viewer none`
still records run.rrd, but `mobets --help` stays quick.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mobets import log
from mobets.core.config import MobetsConfig
from mobets.signals import sigterm_as_interrupt
from mobets.telemetry.viewer import ViewerSpec


def open_telemetry(out_dir: Path, viewer: ViewerSpec, *, run_name: str, cfg: MobetsConfig, rate_hz: float,
                   nice: int = 0):
    """A RerunTelemetry, or None (with one warning line) if the recording cannot be had:
    the run matters more than its recording.

    nice: built on a thread of its own that lowers its priority first (on Linux, nice is
    per thread), so that the threads the Rerun SDK and the worker start inherit it and
    the caller keeps its own."""
    made: dict = {}

    def build() -> None:
        if nice:
            try:
                os.nice(nice)
            except OSError:
                pass
        try:
            from mobets.telemetry.rerun_sink import RerunTelemetry

            made["telemetry"] = RerunTelemetry(out_dir, viewer, run_name=run_name, cfg=cfg, rate_hz=rate_hz)
        except Exception as e:  # noqa: BLE001 - the run goes on without its recording
            made["error"] = e

    builder = threading.Thread(target=build, name="mobets-telemetry-open")
    builder.start()
    builder.join()
    if "error" in made:
        e = made["error"]
        log.get().warning(f"no Rerun recording for this run ({type(e).__name__}: {e})")
        return None
    telemetry = made["telemetry"]
    if telemetry.viewer_error:
        log.get().warning(f"no live view ({telemetry.viewer_error}); recording to {telemetry.rrd}")
    elif telemetry.viewer_url and viewer.mode == "serve":
        where = telemetry.web_viewer_url or telemetry.viewer_url
        log.get().info(f"live view at {where} (rerun --connect {telemetry.viewer_url})")
        if viewer.open_to_the_network:
            log.get().warning(f"--viewer serve={viewer.bind}: the live view listens on {viewer.bind}, so "
                              "anyone who can reach this machine can watch the robot's stream, or send to it; "
                              "plain --viewer serve keeps it to this machine")
    return telemetry


def close_telemetry(telemetry) -> dict | None:
    """Flush and close; the summary for metrics.json (None without telemetry). Call it
    after the run's files are written: a viewer can hold it up to CLOSE_TIMEOUT_S."""
    if telemetry is None:
        return None
    known = telemetry.viewer_error  # said when it was opened: once is enough
    result = telemetry.close()
    if result.get("dropped_chunks"):
        log.get().warning(f"the live view fell behind and dropped {result['dropped_rows']} rows "
                          f"(run.rrd lacks them too; timeseries.csv has every row)")
    if result.get("viewer_error") and result["viewer_error"] != known:
        log.get().warning(f"live view: {result['viewer_error']}")
    return result


def close_into(telemetry, metrics: dict, write) -> None:
    """Close the telemetry and rewrite the run's metrics with its summary. A Ctrl-C while a
    viewer holds up the close still leaves metrics.json whole (and is passed on)."""
    try:
        metrics["telemetry"] = close_telemetry(telemetry)
    except KeyboardInterrupt:
        metrics["telemetry"] = {"rrd": str(telemetry.rrd), "closed": "interrupted while closing"}
        raise
    finally:
        write(metrics)


def hold_serving(telemetry) -> None:
    """With --viewer serve the stream lives in this process: keep serving after the run
    until Ctrl-C (or SIGTERM), so that a viewer can still connect and look."""
    if telemetry is None or telemetry.viewer.mode != "serve" or telemetry.viewer_error:
        return
    where = telemetry.web_viewer_url or telemetry.viewer_url
    log.get().info(f"the run is done; still serving it at {where} (Ctrl-C to stop)")
    try:
        with sigterm_as_interrupt():
            while True:
                time.sleep(1.0)
    except KeyboardInterrupt:
        pass


class OpeningTelemetry:
    """A run's telemetry opened on a thread of its own, so that the loop need not wait
    for it (Rerun's import and set-up are a second of a short run's start-up, more for a
    viewer): rows submitted before it is open are kept and go first, in order, so the
    recording still has every row. submit_rows is the drain's; result() the end's."""

    def __init__(self, open_it: Callable[[], object]):
        self._telemetry = None
        self._open = False
        self._backlog: list = []
        self._opener = threading.Thread(target=self._run, args=(open_it,), name="mobets-telemetry-opening")
        self._opener.start()

    def _run(self, open_it: Callable[[], object]) -> None:
        try:
            self._telemetry = open_it()
        finally:
            self._open = True

    @property
    def is_open(self) -> bool:
        """Whether the opening has ended (with a recording or without one)."""
        return self._open

    def submit_rows(self, rows) -> None:
        if not self._open:
            self._backlog.append(rows)
            return
        self._send_backlog()
        if self._telemetry is not None:
            self._telemetry.submit_rows(rows)

    def _send_backlog(self) -> None:
        backlog, self._backlog = self._backlog, []
        if self._telemetry is not None:
            for rows in backlog:
                self._telemetry.submit_rows(rows)

    def wait(self) -> None:
        """Until the opening has ended (rows submitted meanwhile still wait for result())."""
        self._opener.join()

    def result(self):
        """The RerunTelemetry (or None), once open, with every row submitted so far."""
        self._opener.join()
        self._send_backlog()
        return self._telemetry
