"""The lab commands: ports, scan, check, bench (mobets/lab/ does the work)."""

from __future__ import annotations

import json

import click


@click.command(short_help="The serial ports, CAN interfaces and running emulators.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object on stdout, for scripts.")
def ports(as_json: bool) -> None:
    """The serial ports (USB description, serial number, an FTDI adapter's latency timer
    and its fix), the SocketCAN interfaces, and the `mobets emulate` processes serving now."""
    from mobets.lab.ports import describe, find_ports

    found = find_ports()
    click.echo(json.dumps(found.as_dict(), indent=2) if as_json else "\n".join(describe(found)))
