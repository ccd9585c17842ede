"""The lab commands: ports, scan, check, bench (mobets/lab/ does the work)."""

from __future__ import annotations

import contextlib
import json
import sys

import click

from mobets.cli.options import config_option, set_option
from mobets.core.config import DEFAULT_CONFIG, load_config, load_scenario, scenario_path
from mobets.exits import NotReady
from mobets.firmware_mock.servo_variants import SERVO_HELP
from mobets.lab.scan import DEFAULT_BAUDS

quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress line on stderr.")


@click.command(short_help="The serial ports, CAN interfaces and running emulators.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object on stdout, for scripts.")
def ports(as_json: bool) -> None:
    """The serial ports (USB description, serial number, an FTDI adapter's latency timer
    and its fix), the SocketCAN interfaces, and the `mobets emulate` processes serving now."""
    from mobets.lab.ports import describe, find_ports

    found = find_ports()
    click.echo(json.dumps(found.as_dict(), indent=2) if as_json else "\n".join(describe(found)))


class Progress:
    """One line on stderr, rewritten in place on a terminal; nothing when --quiet or piped
    (a log has no use for a hundred updates)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self._width = 0

    def say(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write("\r" + text.ljust(self._width))
            sys.stderr.flush()
            self._width = len(text)

    def done(self) -> None:
        if self.enabled and self._width:
            sys.stderr.write("\r" + " " * self._width + "\r")
            sys.stderr.flush()


@contextlib.contextmanager
def _robot_or_emulator(cfg, config_path, port, can_spec, emulate: bool, servos=()):
    """(servos' port, wheel bus spec): the robot's as given, or those of an emulator
    started here in lock-step (nothing moves unless a command drives it) and stopped after."""
    if not emulate:
        yield port, can_spec
        return
    from mobets.firmware_mock.emulator import Emulator, EmulatorOptions

    scenario = load_scenario(scenario_path(cfg, config_path))
    emulator = Emulator(cfg, scenario, EmulatorOptions(lockstep=True, servos=tuple(servos))).start()
    try:
        yield emulator.ports["dynamixel"], f"slcan:{emulator.ports['can']}"
    finally:
        emulator.stop()


def _parsed(parse, value):
    try:
        return parse(value)
    except ValueError as e:
        raise click.BadParameter(str(e)) from None


@click.command(short_help="Find every servo on a port: ID, model, firmware, baud, protocol.")
@click.option("--port", required=True, metavar="DEV|URL", help="The servos' port, e.g. /dev/ttyUSB0.")
@click.option("--protocol", type=click.Choice(["1", "2", "both"]), default="both", show_default=True,
              help="Protocol 2.0 (a broadcast ping per baud), 1.0 (a ping per ID), or both.")
@click.option("--baud", "bauds", default=",".join(map(str, DEFAULT_BAUDS)), show_default=True, metavar="LIST",
              help="The rates to try, in bit/s, comma-separated; 'all' for every Dynamixel rate.")
@click.option("--ids", default="0-252", show_default=True, metavar="RANGE", help="The IDs to look for, e.g. 1-3,10.")
@click.option("--json", "as_json", is_flag=True, help="One JSON list on stdout, for scripts.")
@quiet_option
def scan(port: str, protocol: str, bauds: str, ids: str, as_json: bool, quiet: bool) -> None:
    """Find every Dynamixel servo on PORT. Exit 6 when none answers."""
    from mobets.lab.scan import describe, parse_bauds, parse_ids, scan as scan_port

    rates, wanted = _parsed(parse_bauds, bauds), _parsed(parse_ids, ids)
    protocols = (2, 1) if protocol == "both" else (int(protocol),)
    progress = Progress(not quiet)
    try:
        found = scan_port(port, protocols, rates, wanted, progress=lambda s: progress.say(
            f"scan: Protocol {s.protocol}.0 at {s.baud} bps: {s.done}/{s.total} IDs; {s.found} found"))
    finally:
        progress.done()
    if as_json:
        click.echo(json.dumps([s.as_dict() for s in found], indent=2))
    elif found:
        click.echo("\n".join(describe(found)))
    if not found:
        asked = f"Protocol {' and '.join(f'{p}.0' for p in protocols)} at {', '.join(map(str, rates))} bps"
        raise NotReady(f"no servo answered on {port} ({asked}, IDs {ids}); check the servos' power (their LED "
                       "blinks once at power-on) and cable, or try --baud all")


@click.command(short_help="Check everything `run` needs: port, servos, wheel boards; OK/WARN/FAIL.")
@config_option
@click.option("--port", default=None, metavar="DEV|URL", help="The servos' port, e.g. /dev/ttyUSB0.")
@click.option("--can", "can_spec", default=None, metavar="IFACE:CHANNEL",
              help="The wheel boards' bus, e.g. slcan:/dev/ttyACM0 [default: the servos only].")
@click.option("--emulate", is_flag=True, help="Check the emulated robot (started and stopped here).")
@click.option("--servo", "servos", multiple=True, metavar="SPEC", help=f"With --emulate: {SERVO_HELP}")
@click.option("--json", "as_json", is_flag=True, help="One JSON list of findings on stdout, for scripts.")
@set_option
def check(config_path, port, can_spec, emulate, servos, as_json, overrides) -> None:
    """One line per thing `mobets run` needs, OK, WARN or FAIL, read-only (nothing is
    written, nothing moves). Exit 0 when nothing failed, 6 when something did."""
    from mobets.lab.check import Level, describe, run_check, worst

    if emulate == (port is not None):
        raise click.UsageError("give exactly one of --emulate or --port DEV")
    if servos and not emulate:
        raise click.UsageError("--servo needs --emulate")
    cfg = load_config(config_path, overrides)
    source = str(config_path or DEFAULT_CONFIG) + (f" with {len(overrides)} --set" if overrides else "")
    with _robot_or_emulator(cfg, config_path, port, can_spec, emulate, servos) as (port, can_spec):
        findings = run_check(cfg, port, can_spec, source)
    click.echo(json.dumps([f.as_dict() for f in findings], indent=2) if as_json else "\n".join(describe(findings)))
    if worst(findings) is Level.FAIL:
        failed = [f"{f.subject} {f.item}" for f in findings if f.level is Level.FAIL]
        raise NotReady(f"{len(failed)} check(s) failed: {', '.join(failed)}")
