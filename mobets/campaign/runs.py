"""One run of a campaign: run it into its folder, and its row of the campaign table.

A simulation runs in the calling process (a pool's worker, a Ray task), so that a worker
pays the imports and the compiled model's loading once for all its runs. A lock-step run
is `mobets run --emulate --lockstep` in a process of its own, as a user would start it:
the loop, the emulator and the ptys between them are the real ones.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from mobets.campaign.spec import RunSpec
from mobets.core.config import ConfigError, load_config
from mobets.core.scenario import load_scenario
from mobets.outputs import METRICS_FILE

CAMPAIGN_RUN_FILE = "campaign_run.json"  # the spec a run folder was made for
RUNS_DIR, LOGS_DIR = "runs", "logs"
JOINTS = ("R", "L", "1", "2", "3")
LOCKSTEP_TIMEOUT_S = 3600.0


def run_dir(out_root: Path, spec: RunSpec) -> Path:
    return out_root / RUNS_DIR / spec.run_id


def finished_row(out_root: Path, spec: RunSpec) -> dict | None:
    """The row of a run already in its folder for this very spec (a resumed campaign), or None."""
    folder = run_dir(out_root, spec)
    try:
        made_for = json.loads((folder / CAMPAIGN_RUN_FILE).read_text())
        metrics = json.loads((folder / METRICS_FILE).read_text())
    except (OSError, ValueError):
        return None
    return row(spec, metrics, made_for.get("wall_s"), "done") if made_for.get("spec") == spec.as_dict() else None


def run_one(spec: RunSpec, out_root: str) -> dict:
    """Run spec into its folder; its row. Never raises for the run's own failure: a run
    that could not run is a row whose status says why, and is run again on resume."""
    root = Path(out_root)
    folder = run_dir(root, spec)
    start = time.monotonic()
    try:
        metrics = _simulate(spec, folder) if spec.mode == "simulate" else _lockstep(spec, folder, root)
    except ConfigError as e:
        return row(spec, None, time.monotonic() - start, f"bad input: {e}")
    except Exception as e:  # noqa: BLE001 - one run's failure is its row, not the campaign's end
        return row(spec, None, time.monotonic() - start, f"failed: {type(e).__name__}: {e}")
    wall = time.monotonic() - start
    if metrics.get("exit") == "interrupted":  # cut short: not this run's result, so run again on resume
        return row(spec, metrics, wall, "interrupted")
    (folder / CAMPAIGN_RUN_FILE).write_text(json.dumps({"spec": spec.as_dict(), "wall_s": wall}, indent=2) + "\n")
    return row(spec, metrics, wall, "done")


def _simulate(spec: RunSpec, folder: Path) -> dict:
    from mobets.simulate_command import record_into, simulate_into

    cfg = load_config(spec.config, spec.overrides)
    done = simulate_into(folder, cfg, load_scenario(spec.scenario), spec.controller, spec.duration_s, spec.rate_hz,
                         Path(spec.config))
    if done is None:
        raise RuntimeError("interrupted before its first tick")
    metrics, result = done
    if spec.recording:
        record_into(folder, cfg, spec.controller, spec.rate_hz, metrics, result)
    return metrics


def lockstep_argv(spec: RunSpec, folder: Path) -> list[str]:
    """The `mobets run` command line of a lock-step run, as a user would type it."""
    # no figures per run: `mobets report` draws the campaign's
    argv = ["run", "--emulate", "--lockstep", "--viewer", "none", "--no-figures", "--config", spec.config,
            "--scenario", spec.scenario,
            "--controller", spec.controller, "--rate", repr(spec.rate_hz), "--duration", repr(spec.duration_s),
            "--link", spec.link, "--out", str(folder)]
    argv += [a for f in spec.faults for a in ("--fault", f)]
    argv += ["--latency-ms", spec.latency_ms] if spec.latency_ms else []
    return argv + [a for o in spec.overrides for a in ("--set", o)]


def _lockstep(spec: RunSpec, folder: Path, root: Path) -> dict:
    log_path = root / LOGS_DIR / f"{spec.run_id}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("w") as log:
        done = subprocess.run([sys.executable, "-c", "from mobets.cli import console_main; console_main()", *lockstep_argv(spec, folder)],
                              stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=LOCKSTEP_TIMEOUT_S)
    try:
        return json.loads((folder / METRICS_FILE).read_text())
    except (OSError, ValueError):
        last = log_path.read_text().strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"exit {done.returncode} without metrics.json: {last[0]} (see {log_path})") from None


# -- the row ------------------------------------------------------------------------------------

def row(spec: RunSpec, metrics: dict | None, wall_s: float | None, status: str) -> dict:
    """The campaign table's row: the run's labels, then what it achieved."""
    out: dict = {"run": spec.run_id, **{axis: label for axis, label in spec.labels}, "status": status}
    out.update(_metric_cells(metrics or {}))
    out["wall_s"] = wall_s
    return out


def _metric_cells(m: dict) -> dict:
    t, c, e = m.get("tracking", {}), m.get("control", {}), m.get("eso", {})
    steady = t.get("steady") or {}
    cells = {
        "exit": m.get("exit"),
        "converged": t.get("converged"),
        "convergence_time_s": t.get("convergence_time_s"),
        "ee_rms_mm": t.get("ee_rms_mm"),
        "ee_rms_mm_after_convergence": t.get("ee_rms_mm_after_convergence"),
        "ee_max_mm_after_convergence": t.get("ee_max_mm_after_convergence"),
        "steady_rms_mm": steady.get("rms_mm"),
        "steady_max_mm": steady.get("max_mm"),
        "mp_max_mm": t.get("mp_max_mm"),
        "eso_error": e.get("disturbance_rel_rms_error"),
    }
    for key, values in (("chattering", c.get("chattering")), ("torque_rms", c.get("torque_rms"))):
        for joint, v in zip(JOINTS, values or [None] * len(JOINTS)):
            cells[f"{key}_{joint}"] = v
    return cells


METRIC_COLUMNS = tuple(_metric_cells({}))  # the table's metric columns, in order
