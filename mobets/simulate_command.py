"""`mobets simulate` end to end: build, run, measure, write, summarise."""

from __future__ import annotations

from pathlib import Path

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.metrics import run_metrics
from mobets import log
from mobets.outputs import default_out_dir, prepare_out_dir, write_metrics, write_run
from mobets.provenance import write_provenance
from mobets.report.run_figures import draw_run_figures
from mobets.simulate import RunResult, Simulation
from mobets.summary import summary_table
from mobets.telemetry.live import close_into, hold_serving, open_telemetry
from mobets.telemetry.viewer import ViewerSpec


def simulation_metrics(cfg: MobetsConfig, scenario: ScenarioConfig, controller: str, rate_hz: float,
                       duration_s: float, result) -> dict:
    ts = result.timeseries
    simulated = float(ts.rows / rate_hz)
    return {
        "controller": controller,
        "mode": "simulate",
        "rate_hz": float(rate_hz),
        "duration_s": float(duration_s),
        "exit": result.exit,
        "exit_reason": result.exit_reason,
        "scenario": scenario.name,
        "boundary_layer": cfg.controller.boundary_layer,
        "discretization": cfg.controller.discretization,
        **run_metrics(ts, cfg.metrics.convergence_threshold_mm),
        "simulation": {
            "ticks": ts.rows,
            "simulated_s": simulated,
            "wall_time_s": result.wall_time_s,
            "real_time_factor": simulated / result.wall_time_s if result.wall_time_s > 0 else None,
        },
    }


def simulate_into(out_dir: Path, cfg: MobetsConfig, scenario: ScenarioConfig, controller: str, duration_s: float,
                  rate_hz: float, config_path: Path) -> tuple[dict, RunResult] | None:
    """One simulation, its folder written (provenance, timeseries, metrics): the metrics
    and the result, or None when it was interrupted before its first tick."""
    prepare_out_dir(out_dir)
    write_provenance(out_dir, cfg, scenario, None)
    result = Simulation(cfg, scenario, controller, duration_s, rate_hz).run()
    if result.timeseries.rows == 0:
        return None
    metrics = simulation_metrics(cfg, scenario, controller, rate_hz, duration_s, result)
    metrics["config"] = str(config_path)
    write_run(out_dir, metrics, result.timeseries)  # first: the viewer must not be able to lose the run
    return metrics, result


def record_into(out_dir: Path, cfg: MobetsConfig, controller: str, rate_hz: float, metrics: dict, result: RunResult,
                viewer: ViewerSpec = ViewerSpec("none")) -> None:
    """run.rrd (and any viewer) from a finished simulation; metrics.json gets the telemetry's figures."""
    # The simulation runs faster than real time in this process: its recording (and any
    # viewer) gets the whole run once it is done.
    telemetry = open_telemetry(out_dir, viewer, run_name=f"simulate {controller}", cfg=cfg, rate_hz=rate_hz)
    try:
        if telemetry is not None:
            telemetry.log_timeseries(result.timeseries)
            hold_serving(telemetry)
    finally:
        close_into(telemetry, metrics, lambda m: write_metrics(out_dir, m))


def run_simulate(cfg: MobetsConfig, scenario: ScenarioConfig, controller: str, duration_s: float | None,
                 rate_hz: float | None, out_dir: Path | None, config_path: Path,
                 viewer: ViewerSpec = ViewerSpec("none"), figures: bool = True) -> int:
    duration_s = duration_s if duration_s is not None else cfg.trajectory.duration_s
    rate_hz = rate_hz if rate_hz is not None else cfg.loop.rate_hz
    out_dir = out_dir or default_out_dir("simulate", controller)
    done = simulate_into(out_dir, cfg, scenario, controller, duration_s, rate_hz, config_path)
    if done is None:
        log.get().info("interrupted before the first tick; nothing to write")
        return 130
    metrics, result = done
    print(summary_table(metrics, out_dir))
    # none for a run a person stopped, nor a viewer held open after a drawing they cut short
    if figures and result.exit == "completed" and draw_run_figures(out_dir).interrupted:
        viewer = ViewerSpec("none")
    record_into(out_dir, cfg, controller, rate_hz, metrics, result, viewer)
    return 0 if result.exit == "completed" else 130
