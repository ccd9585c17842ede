"""Loading the run directories a report compares: metrics.json and timeseries.csv.

Every way a directory can be unusable ends in a ReportError of one line that names the
path and what to do, so that the command line can print it without a traceback.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mobets.outputs import METRICS_FILE, TIMESERIES_FILE
from mobets.timeseries import Timeseries, read_csv

_WRITTEN_BY = "is this a directory written by mobets simulate or mobets run?"


class ReportError(Exception):
    """A run directory (or the output directory) cannot be used; the message is one line."""


@dataclass(frozen=True)
class Run:
    path: Path
    metrics: dict
    timeseries: Timeseries
    label: str = ""  # set by load_runs, since it depends on the other runs

    @property
    def controller(self) -> str:
        return str(self.metrics.get("controller", "?"))

    @property
    def mode(self) -> str:
        mode = str(self.metrics.get("mode", "?"))
        mode = f"{mode}, lock-step" if self.metrics.get("lockstep") else mode
        return f"{mode}, truncated" if self.truncated else mode

    @property
    def truncated(self) -> bool:
        return self.metrics.get("exit") == "truncated"


def _read_metrics(path: Path) -> dict:
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"{path}: cannot read it ({e.__class__.__name__}: {e})") from None
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: not valid JSON (line {e.lineno}: {e.msg}); rerun the run that wrote it") from None
    if not isinstance(metrics, dict) or "controller" not in metrics:
        raise ReportError(f"{path}: not the metrics of a run (no 'controller' key); {_WRITTEN_BY}")
    return metrics


def _read_timeseries(path: Path) -> Timeseries:
    try:
        with path.open() as f:  # the lines that count: the header and a first tick (not the units line)
            lines = sum(1 for line, _ in zip((x for x in f if x.strip() and not x.startswith("#")), range(2)))
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"{path}: cannot be read ({e}); rerun the run that wrote it") from None
    if lines == 0:
        raise ReportError(f"{path}: is empty; rerun the run that wrote it")
    if lines == 1:
        raise ReportError(f"{path}: has a header and no ticks; report only runs that wrote their ticks")
    try:
        with warnings.catch_warnings():
            # An empty file is an error of its own (no ticks, below), not a numpy warning.
            warnings.simplefilter("ignore", UserWarning)
            ts = read_csv(path)
    except KeyError as e:
        raise ReportError(f"{path}: column {e} missing; is it a timeseries.csv of this version of mobets?") from None
    except (OSError, UnicodeDecodeError, ValueError, IndexError) as e:
        reason = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        raise ReportError(f"{path}: cannot be read as a timeseries ({reason}); rerun the run that wrote it") from None
    if ts.rows == 0:
        raise ReportError(f"{path}: has no ticks; report only runs that wrote their ticks")
    if not np.all(np.isfinite(ts.time)):
        raise ReportError(f"{path}: its time column holds a value that is not a number; the file is damaged, "
                          "rerun the run that wrote it")
    return ts


def _truncated_run(directory: Path) -> Run | None:
    """A run whose process was killed before it wrote its files, from the ticks it flushed
    (mobets.run.partial): its tracking as the sensors measured it, marked truncated."""
    from mobets.core.config import ConfigError, parse_config
    from mobets.core.model import nominal_robot
    from mobets.core.model.kinematics import Kinematics
    from mobets.metrics import run_metrics
    from mobets.run.partial import PARTIAL_ROWS, read_partial
    from mobets.run.results import timeseries

    try:
        found = read_partial(directory)
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise ReportError(f"{directory / PARTIAL_ROWS}: cannot be read ({e}); the run left it damaged") from None
    if found is None:
        return None
    header, rows = found
    rows = rows[rows[:, 0] >= 0]  # on the path: the approach before it is not the run's
    if not len(rows):
        raise ReportError(f"{directory}: a truncated run that flushed no tick on its path — nothing to report")
    try:
        cfg = parse_config(header.pop("config"), str(directory / "run.partial.json"))
    except (ConfigError, KeyError) as e:
        raise ReportError(f"{directory}: the truncated run's configuration cannot be read ({e})") from None
    ts = timeseries(rows, None, bool(header.get("lockstep")), Kinematics(nominal_robot(cfg)))
    reason = (f"truncated: the run's process ended at t = {ts.time[-1]:.3f} s without writing its results; "
              f"{ts.rows} ticks were flushed")
    metrics = {**header, "exit": "truncated", "exit_reason": reason, **run_metrics(ts, cfg.metrics.convergence_threshold_mm),
               "tracking_source": "measured (sensors and odometry)"}
    return Run(directory, metrics, ts)


def load_run(directory: Path) -> Run:
    directory = Path(directory)
    if not directory.exists():
        raise ReportError(f"{directory}: no such directory; give the output directory of a run (its --out)")
    if not directory.is_dir():
        raise ReportError(f"{directory}: not a directory; give the directory holding {METRICS_FILE} and "
                          f"{TIMESERIES_FILE}, not a file")
    metrics_path = directory / METRICS_FILE
    if not metrics_path.is_file():
        truncated = _truncated_run(directory)
        if truncated is not None:
            return truncated
        raise ReportError(f"{directory}: no {METRICS_FILE} — {_WRITTEN_BY}")
    metrics = _read_metrics(metrics_path)
    ts_path = directory / TIMESERIES_FILE
    if not ts_path.is_file() and (truncated := _truncated_run(directory)) is not None:
        return replace(truncated, metrics={**truncated.metrics, "exit_reason": f"{truncated.metrics['exit_reason']} "
                                           f"(it ended: {metrics.get('exit')}: {metrics.get('exit_reason')})"})
    if not ts_path.is_file():
        # A run that stopped before its first tick writes only its metrics: say why it stopped.
        why = f" (the run ended: {metrics.get('exit')}: {metrics.get('exit_reason')})" if "exit" in metrics else ""
        raise ReportError(f"{directory}: no {TIMESERIES_FILE}{why} — report only runs that wrote their ticks")
    return Run(directory, metrics, _read_timeseries(ts_path))


def run_labels(runs: list[Run]) -> list[str]:
    """Controller and mode; the directory too where two runs would read the same."""
    base = [f"{r.controller.upper()} ({r.mode})" for r in runs]
    labels = [f"{b[:-1]}, {r.path.name or r.path})" if base.count(b) > 1 else b for b, r in zip(base, runs)]
    # Two directories of the same name (a/x, b/x), or one given twice: fall back to the path, then a count.
    labels = [f"{b[:-1]}, {r.path})" if labels.count(lab) > 1 else lab for lab, b, r in zip(labels, base, runs)]
    return [lab if labels[:i].count(lab) == 0 else f"{lab} #{labels[:i].count(lab) + 1}"
            for i, lab in enumerate(labels)]


def load_runs(directories: list[Path]) -> list[Run]:
    if not directories:
        raise ReportError("no run directory given; name one or more directories written by mobets simulate or run")
    runs = [load_run(Path(d)) for d in directories]
    return [replace(r, label=lab) for r, lab in zip(runs, run_labels(runs))]
