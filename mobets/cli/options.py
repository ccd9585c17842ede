"""The options several commands share, each defined once."""

from __future__ import annotations

from pathlib import Path

import click

from mobets.core.config import DEFAULT_CONFIG
from mobets.core.control.names import CONTROLLER_NAMES
from mobets.firmware_mock.fault_grammar import FAULT_HELP
from mobets.firmware_mock.servo_variants import SERVO_HELP


config_option = click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
                             default=None, help=f"Configuration file [default: {DEFAULT_CONFIG.relative_to(Path.cwd()) if DEFAULT_CONFIG.is_relative_to(Path.cwd()) else DEFAULT_CONFIG}].")
set_option = click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
                          help="Override a configuration value, e.g. --set controller.boundary_layer=0 (repeatable).")


def _latency(ctx, param, value):
    if value is None:
        return None
    try:
        parts = tuple(float(x) for x in value.split(","))
    except ValueError:
        parts = ()
    if len(parts) not in (2, 3) or not all(0.0 <= p < 1e3 for p in parts):
        raise click.BadParameter(f"{value!r}: give READ,WRITE[,WHEELS] in ms (each >= 0), e.g. 0.5,2.0,1.5")
    return parts


latency_option = click.option(
    "--latency-ms", "latency_ms", callback=_latency, default=None, metavar="READ,WRITE[,WHEELS]",
    help="With --lockstep: play a real-time loop's delays, the same every cycle: the servos' state READ ms old at "
         "each tick (the wheels' WHEELS ms, default READ) and each torque acting WRITE ms after it. A real-time "
         "run's own are in its metrics.json (loop.delays_ms).")


controller_option = click.option(
    "--controller", type=click.Choice(CONTROLLER_NAMES), default="eso-nftsm", show_default=True,
    help="The control law: the paper's ESO-NFTSM (an extended state observer feeding the sliding mode), or plain "
         "NFTSM, its baseline.")


def _viewer(ctx, param, value):
    from mobets.telemetry.viewer import default_viewer, parse_viewer

    if value is None:
        return default_viewer()
    try:
        return parse_viewer(value)
    except ValueError as e:
        raise click.BadParameter(str(e)) from None


viewer_option = click.option(
    "--viewer", callback=_viewer, default=None, metavar="spawn|serve[=ADDR]|connect[=URL]|none",
    help="Live view in Rerun: spawn a viewer, serve one (gRPC and web, on this machine only; serve=0.0.0.0 "
         "opens it to the network; kept up after the run until Ctrl-C), "
         "connect to a running one (connect=rerun+http://HOST:9876/proxy; plain connect: this machine), or none. "
         "Every run also records run.rrd in its --out directory. [default: spawn with a display, else none]")


def scenario_option(help: str):
    return click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        help=help)


def emulation_options(within_run: bool):
    """The emulator's own options, defined once: `mobets run` takes them for --emulate and
    `mobets emulate` for itself, and both build one EmulationRequest from them
    (emulation_request), which `run` hands to its emulator as argv."""
    emulated = "With --emulate: " if within_run else ""
    options = [
        click.option("--protocol", type=click.Choice(["1", "2"]), default=None,
                     help="Servo firmware: 2 = MX-64(2.0), 1 = stock MX-64T [default: dynamixel.protocol]."),
        click.option("--link", type=click.Choice(["serial", "xbee"]), default="serial", show_default=True,
                     help=f"{emulated}the arm's link: a serial adapter, or Zigbee radios (latency, throughput)."),
        click.option("--fault", "faults", multiple=True, metavar="SPEC",
                     help=f"{emulated}inject a fault: {FAULT_HELP}"),
        click.option("--servo", "servos", multiple=True, metavar="SPEC", help=f"{emulated}{SERVO_HELP}"),
        click.option("--lockstep", is_flag=True,
                     help=f"{emulated}one physics period per control cycle, so that a run is reproducible."),
        click.option("--no-wire-time", is_flag=True,
                     help=f"{emulated}the servos' replies leave at once, without the wire time at the baud "
                          "(benchmarks; lock-step never times the buses)."),
        latency_option,
    ]

    def decorate(f):
        for option in reversed(options):
            f = option(f)
        return f
    return decorate


def emulation_request(params: dict, rate_hz: float | None):
    """The EmulationRequest that a command's parsed options (emulation_options, --config,
    --scenario, --set) ask for, at the control rate given."""
    from mobets.emulation import EmulationRequest

    protocol = params["protocol"]
    return EmulationRequest(config_path=params["config_path"], scenario_path=params["scenario_file"],
                            overrides=tuple(params["overrides"]), protocol=int(protocol) if protocol else None,
                            link=params["link"], faults=tuple(params["faults"]), lockstep=params["lockstep"],
                            rate_hz=rate_hz, wire_time=not params["no_wire_time"], latency_ms=params["latency_ms"],
                            servos=tuple(params["servos"]))


figures_option = click.option(
    "--figures/--no-figures", default=True, show_default=True, envvar="MOBETS_FIGURES", show_envvar=True,
    help="Draw the run's figures (the paper's, as PNG) and report.md into DIR/figures/ once its files are written "
         "(a few seconds; MOBETS_FIGURES=0 skips them where many runs are made); `mobets report DIR` draws them "
         "later too.")


def run_options(verb: str, rate_default: str, out_default: str):
    """--duration, --rate and --out, as `simulate` and `run` both take them."""
    def decorate(f):
        f = click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                         help=f"Output directory [default: {out_default}].")(f)
        f = click.option("--rate", type=click.FloatRange(min=0, min_open=True), default=None,
                         help=f"Control rate in Hz [default: {rate_default}].")(f)
        return click.option("--duration", type=click.FloatRange(min=0, min_open=True), default=None,
                            help=f"Seconds to {verb} [default: the trajectory's duration].")(f)
    return decorate
