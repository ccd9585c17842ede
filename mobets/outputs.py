"""What every run leaves in its output directory: metrics.json and the timeseries."""

from __future__ import annotations

import json
import math
import os
from datetime import datetime, timezone
from pathlib import Path

from mobets.core.config import ConfigError
from mobets.timeseries import Timeseries

TIMESERIES_FILE = "timeseries.csv"
METRICS_FILE = "metrics.json"


def default_out_dir(mode: str, controller: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{mode}-{controller}"


def _clean(x):
    """JSON has no NaN or inf: write them as null rather than as invalid JSON."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def write_run(out_dir: Path, metrics: dict, timeseries: Timeseries) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    timeseries.write_csv(out_dir / TIMESERIES_FILE)
    write_metrics(out_dir, metrics)


def write_metrics(out_dir: Path, metrics: dict) -> None:
    (out_dir / METRICS_FILE).write_text(json.dumps(_clean(metrics), indent=2) + "\n")


def prepare_out_dir(out_dir: Path) -> None:
    """Create the run's output directory before the run, so that a bad --out is a line and
    exit 2, not a finished run that has nowhere to go."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out_dir}: cannot create the output directory ({e.strerror or e}); "
                          "choose another --out") from None
    if not os.access(out_dir, os.W_OK):
        raise ConfigError(f"--out {out_dir}: the output directory is not writable; choose another --out")
