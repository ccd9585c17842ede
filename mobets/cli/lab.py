"""The lab commands: ports, scan, check, bench (mobets/lab/ does the work)."""

from __future__ import annotations

import json
import sys

import click

from mobets.exits import NotReady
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
