"""Opening a run's Rerun telemetry from a command, so that a viewer never stops a run.

The SDK is imported here, on first use, not when the command line starts: `--viewer none`
still records run.rrd, but `mobets --help` stays quick.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mobets.config import MobetsConfig
from mobets.telemetry.viewer import ViewerSpec


def open_telemetry(out_dir: Path, viewer: ViewerSpec, *, run_name: str, cfg: MobetsConfig, rate_hz: float):
    """A RerunTelemetry, or None (with one warning line) if the recording cannot be had:
    the run matters more than its recording."""
    try:
        from mobets.telemetry.rerun_sink import RerunTelemetry

        telemetry = RerunTelemetry(out_dir, viewer, run_name=run_name, cfg=cfg, rate_hz=rate_hz)
    except Exception as e:  # noqa: BLE001 - the run goes on without its recording
        print(f"mobets: warning: no Rerun recording for this run ({type(e).__name__}: {e})", file=sys.stderr)
        return None
    if telemetry.viewer_error:
        print(f"mobets: warning: no live view ({telemetry.viewer_error}); recording to {telemetry.rrd}",
              file=sys.stderr)
    elif telemetry.viewer_url and viewer.mode == "serve":
        where = telemetry.web_viewer_url or telemetry.viewer_url
        print(f"mobets: live view at {where} (rerun --connect {telemetry.viewer_url})", file=sys.stderr)
    return telemetry


def close_telemetry(telemetry) -> dict | None:
    """Flush and close; the summary for metrics.json (None without telemetry)."""
    if telemetry is None:
        return None
    result = telemetry.close()
    if result.get("dropped_chunks"):
        print(f"mobets: warning: the live view fell behind and dropped {result['dropped_rows']} rows "
              f"(run.rrd lacks them too; timeseries.csv has every row)", file=sys.stderr)
    return result
