"""The `mobets` command line."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from mobets.core.config import (
    DEFAULT_CONFIG,
    ConfigError,
    load_config,
    load_scenario,
    scenario_path,
)
from mobets.core.control.law import CONTROLLERS
from mobets.exits import Exit
from mobets.firmware_mock.fault_grammar import FAULT_HELP
from mobets.signals import sigterm_as_interrupt

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = Exit.OK, Exit.FAILURE, Exit.BAD_INPUT, Exit.INTERRUPTED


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
    "--controller", type=click.Choice(sorted(CONTROLLERS)), default="eso-nftsm", show_default=True,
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
        click.option("--lockstep", is_flag=True,
                     help=f"{emulated}one physics period per control cycle, so that a run is reproducible."),
        click.option("--no-wire-time", is_flag=True,
                     help=f"{emulated}the servos' replies leave at once, without the wire time at the baud (benchmarks)."),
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
                            rate_hz=rate_hz, wire_time=not params["no_wire_time"], latency_ms=params["latency_ms"])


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


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mobets")
def cli() -> None:
    """mobets: ESO-NFTSM control of the Mob-ETS mobile manipulator."""


@cli.command(short_help="Simulate the closed loop in one process.")
@config_option
@scenario_option("Uncertainty scenario of the true robot [default: the one the configuration names].")
@controller_option
@run_options("simulate", "loop.rate_hz", "runs/<time>-simulate-<controller>")
@viewer_option
@set_option
def simulate(config_path, scenario_file, controller, duration, rate, out_dir, viewer, overrides) -> None:
    """Run the closed loop in one process, against the simulated true robot."""
    from mobets.simulate_command import run_simulate

    cfg = load_config(config_path, overrides)
    scenario = load_scenario(scenario_file or scenario_path(cfg, config_path))
    with sigterm_as_interrupt():  # stop, write what there is, exit 130
        code = run_simulate(cfg, scenario, controller, duration, rate, out_dir, config_path or DEFAULT_CONFIG, viewer)
    sys.exit(code)


@cli.command(short_help="Run the hard-timed control loop (emulator or robot).")
@config_option
@click.option("--emulate", is_flag=True, help="Run against the emulator (started and stopped here).")
@click.option("--port", default=None, metavar="DEV|URL",
              help="The servos' port on a real robot, e.g. /dev/ttyUSB0 or xbee:///dev/ttyUSB0?mode=api&remote=...")
@click.option("--can", "can_spec", default=None, metavar="IFACE:CHANNEL",
              help="The wheel boards' CAN bus with --port, e.g. slcan:/dev/ttyACM0 or socketcan:can0.")
@scenario_option("Uncertainty scenario of the emulated robot (with --emulate).")
@controller_option
@run_options("run", "loop.rate_hz on a serial bus; lower over XBee", "runs/<time>-<mode>-<controller>")
@emulation_options(within_run=True)
@viewer_option
@set_option
def run(config_path, emulate, port, can_spec, scenario_file, controller, duration, rate, out_dir, lockstep, faults,
        protocol, link, no_wire_time, latency_ms, viewer, overrides):
    """Run the hard-timed control loop on the emulator (--emulate) or on the robot (--port)."""
    from mobets.outputs import default_out_dir
    from mobets.run.request import RunRequest, default_rate
    from mobets.run.session import run as run_loop

    if emulate == (port is not None):
        raise click.UsageError("give exactly one of --emulate or --port DEV")
    if not emulate and (lockstep or faults or scenario_file or no_wire_time):
        raise click.UsageError("--lockstep, --fault, --scenario and --no-wire-time need --emulate")
    if latency_ms is not None and not lockstep:
        raise click.UsageError("--latency-ms needs --lockstep: a real-time run has delays of its own")
    if port is not None and can_spec is None:
        raise click.UsageError("--port needs --can IFACE:CHANNEL for the wheel boards, e.g. --can slcan:/dev/ttyACM0")
    cfg = load_config(config_path, overrides)
    if protocol is not None:
        cfg = cfg.model_copy(update={"dynamixel": cfg.dynamixel.model_copy(update={"protocol": int(protocol)})})
    mode = "emulate" if emulate else "robot"
    scenario = load_scenario(scenario_file or scenario_path(cfg, config_path)) if emulate else None
    rate = rate or default_rate(cfg, link if emulate else ("xbee" if str(port).startswith("xbee") else "serial"))
    emulation = emulation_request(click.get_current_context().params, rate) if emulate else None
    req = RunRequest(controller=controller, duration_s=duration or cfg.trajectory.duration_s, rate_hz=rate,
                     out_dir=out_dir or default_out_dir(mode, controller), port=port, can=can_spec, emulation=emulation,
                     scenario_name=scenario.name if scenario is not None else None, viewer=viewer)
    sys.exit(run_loop(cfg, req))


@cli.command(short_help="Emulate the robot's devices on two ptys.")
@config_option
@scenario_option("Uncertainty scenario of the emulated robot [default: the one the configuration names].")
@emulation_options(within_run=False)
@click.option("--rate", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Control rate of a lock-step cycle in Hz [default: loop.rate_hz].")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the ground truth (true state, torques, f) to this CSV file.")
@click.option("--status", "status_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="On exit, write which motors still had torque, as JSON, to this file.")
@click.option("--print-ports", is_flag=True, help="Print one JSON line with the pty paths once they are ready.")
@set_option
def emulate(config_path, scenario_file, protocol, link, faults, lockstep, rate, truth_path, no_wire_time, status_path,
            print_ports, latency_ms, overrides):
    """Emulate the robot on two ptys, until SIGINT or SIGTERM."""
    from mobets.emulate_command import run_emulate

    cfg = load_config(config_path, overrides)
    scenario = load_scenario(scenario_file or scenario_path(cfg, config_path))
    if latency_ms is not None and not lockstep:
        raise click.UsageError("--latency-ms needs --lockstep: in real time the delays are the machine's own")
    request = emulation_request(click.get_current_context().params, rate)
    sys.exit(run_emulate(cfg, scenario, request, truth_path, print_ports, status_path))


@cli.command(short_help="The paper's figures and a metrics table for one or more runs.")
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="DIR...")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Where the figures (PNG), report.md and metrics.csv go.")
def report(run_dirs, out_dir) -> None:
    """The paper's figures for runs, overlaid, and their metrics side by side.

    Each DIR is a run's output directory (the --out of mobets simulate or mobets run)."""
    from mobets.report import ReportError, run_report

    try:
        written = run_report(list(run_dirs), out_dir, say=lambda line: click.echo(f"mobets report: {line}", err=True))
    except ReportError as e:
        raise ConfigError(str(e)) from None
    click.echo(f"mobets report: {len(written)} files in {out_dir} (open {out_dir / 'report.md'})")


@cli.command(short_help="Print the robot's URDF.")
@config_option
@set_option
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write here instead of standard output.")
def urdf(config_path, overrides, out_file) -> None:
    """Print the robot's URDF (the model the controllers use), for viewers."""
    from mobets.core.model.description import describe_robot
    from mobets.core.model.urdf import to_urdf

    cfg = load_config(config_path, overrides)
    text = to_urdf(describe_robot(cfg.robot, cfg.actuators))
    if out_file is None:
        click.echo(text, nl=False)
    else:
        out_file.write_text(text)


def main(argv: list[str] | None = None) -> None:
    """Entry point: one line and a non-zero exit for anything a user can fix."""
    try:
        cli.main(args=argv, prog_name="mobets", standalone_mode=False)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        e.show()
        sys.exit(EXIT_BAD_INPUT)
    except click.exceptions.Abort:  # click's name for a KeyboardInterrupt inside a command
        click.echo("mobets: interrupted", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except ConfigError as e:
        for line in str(e).splitlines():
            click.echo(f"mobets: error: {line}", err=True)
        sys.exit(EXIT_BAD_INPUT)
    except KeyboardInterrupt:
        click.echo("mobets: interrupted", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except Exception as e:  # a bug: say so in one line unless asked for the traceback
        if os.environ.get("MOBETS_DEBUG"):
            raise
        click.echo(f"mobets: internal error: {type(e).__name__}: {e} (set MOBETS_DEBUG=1 for the traceback)", err=True)
        sys.exit(EXIT_FAILURE)
