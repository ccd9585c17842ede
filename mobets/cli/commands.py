"""The control commands: simulate, run, emulate, report, urdf."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from mobets.cli.options import (
    config_option,
    controller_option,
    emulation_options,
    emulation_request,
    figures_option,
    run_options,
    scenario_option,
    set_option,
    viewer_option,
)
from mobets.core.config import DEFAULT_CONFIG, ConfigError, load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.signals import sigterm_as_interrupt, terminate_with_parent


@click.command(short_help="Simulate the closed loop in one process.")
@config_option
@scenario_option("Uncertainty scenario of the true robot [default: the one the configuration names].")
@controller_option
@run_options("simulate", "loop.rate_hz", "runs/<time>-simulate-<controller>")
@viewer_option
@figures_option
@set_option
def simulate(config_path, scenario_file, controller, duration, rate, out_dir, viewer, figures, overrides) -> None:
    """Run the closed loop in one process, against the simulated true robot."""
    from mobets.simulate_command import run_simulate

    cfg = load_config(config_path, overrides)
    scenario = load_scenario(scenario_file or scenario_path(cfg, config_path))
    with sigterm_as_interrupt():  # stop, write what there is, exit 130
        code = run_simulate(cfg, scenario, controller, duration, rate, out_dir, config_path or DEFAULT_CONFIG, viewer,
                            figures)
    sys.exit(code)


@click.command(short_help="Run the hard-timed control loop (emulator or robot).")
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
@click.option("--against-lockstep", is_flag=True,
              help="With --emulate in real time: run it once more in lock-step, with the delays this run measured, "
                   "and judge this run's tracking by it (exit 9 past loop.max_rms_over_lockstep).")
@viewer_option
@figures_option
@set_option
def run(config_path, emulate, port, can_spec, scenario_file, controller, duration, rate, out_dir, lockstep, faults,
        servos, protocol, link, no_wire_time, latency_ms, against_lockstep, viewer, figures, overrides):
    """Run the hard-timed control loop on the emulator (--emulate) or on the robot (--port)."""
    from mobets.outputs import default_out_dir
    from mobets.run.request import RunRequest, default_rate
    from mobets.run.session import run as run_loop

    if emulate == (port is not None):
        raise click.UsageError("give exactly one of --emulate or --port DEV")
    if not emulate and (lockstep or faults or servos or scenario_file or no_wire_time):
        raise click.UsageError("--lockstep, --fault, --servo, --scenario and --no-wire-time need --emulate")
    if latency_ms is not None and not lockstep:
        raise click.UsageError("--latency-ms needs --lockstep: a real-time run has delays of its own")
    if against_lockstep and (not emulate or lockstep):
        raise click.UsageError("--against-lockstep needs --emulate in real time (without --lockstep): "
                               "it judges a real-time run by its lock-step twin")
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
                     scenario_name=scenario.name if scenario is not None else None, viewer=viewer, scenario=scenario,
                     against_lockstep=against_lockstep, figures=figures)
    sys.exit(run_loop(cfg, req))


@click.command(short_help="Emulate the robot's devices on two ptys.")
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
# `mobets run --emulate` watches its emulator's lag itself, over its own control window:
# a second watch in the emulator wrote the same shared slot over another window.
@click.option("--host-watches", is_flag=True, hidden=True)
@set_option
def emulate(config_path, scenario_file, protocol, link, faults, servos, lockstep, rate, truth_path, no_wire_time,
            status_path, print_ports, host_watches, latency_ms, overrides):
    """Emulate the robot on two ptys, until SIGINT or SIGTERM."""
    from mobets.emulate_command import run_emulate

    cfg = load_config(config_path, overrides)
    scenario = load_scenario(scenario_file or scenario_path(cfg, config_path))
    if latency_ms is not None and not lockstep:
        raise click.UsageError("--latency-ms needs --lockstep: in real time the delays are the machine's own")
    request = emulation_request(click.get_current_context().params, rate)
    if host_watches:
        # `mobets run`'s child, in a session of its own: it serves until told, so a run
        # killed (SIGKILL, a twin's SIGTERM at its start) would leave it serving for ever
        terminate_with_parent(os.getppid())
    sys.exit(run_emulate(cfg, scenario, request, truth_path, print_ports, status_path, own_watch=not host_watches))


@click.command(short_help="The paper's figures and a metrics table for one or more runs.")
@click.argument("run_dirs", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="DIR...")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Where the figures (PNG), report.md and metrics.csv go.")
def report(run_dirs, out_dir) -> None:
    """The paper's figures for runs, overlaid, and their metrics side by side.

    Each DIR is a run's output directory (the --out of mobets simulate or mobets run), or
    one campaign's (mobets sweep's --out): its metrics against each axis, and heat maps."""
    from mobets.report import ReportError, run_report

    try:
        written = run_report(list(run_dirs), out_dir, say=lambda line: click.echo(f"mobets report: {line}", err=True))
    except ReportError as e:
        raise ConfigError(str(e)) from None
    click.echo(f"mobets report: {len(written)} files in {out_dir} (open {out_dir / 'report.md'})")


@click.command(short_help="Print the robot's URDF.")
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
