"""The `mobets` command line: the group, its commands, and the one place errors become exit codes."""

from __future__ import annotations

import os
import sys

import click

from mobets.cli.commands import emulate, report, run, simulate, urdf
from mobets.cli.campaign import sweep, tune
from mobets.cli.lab import bench, check, jog, ports, scan, setup
from mobets.core.config import ConfigError
from mobets.core.process_exit import skip_final_collection
from mobets.drivers.dynamixel.errors import DynamixelError
from mobets.drivers.transport import TransportError
from mobets.drivers.wheels.errors import WheelBusError
from mobets import log
from mobets.exits import Exit, NotReady
from mobets.loop.failure import BAD_INPUT

# Typed, never by their text: the user's to fix (a port that is not there, not ours), and
# what a device or its link refused (exit 4, as a run that could not start).
BAD_INPUT_ERRORS = BAD_INPUT
DEVICE_ERRORS = (DynamixelError, WheelBusError, TransportError)

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = Exit.OK, Exit.FAILURE, Exit.BAD_INPUT, Exit.INTERRUPTED


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="mobets")
def cli() -> None:
    """mobets: ESO-NFTSM control of the Mob-ETS mobile manipulator."""


def _verbosity(level: int):
    def set_level(ctx, param, value):
        if value:
            log.configure(level)
    return set_level


VERBOSITY = (  # defined once, on every command: what is said on stderr besides the warnings
    click.Option(["--verbose", "-v"], is_flag=True, expose_value=False, is_eager=True, callback=_verbosity(log.VERBOSE),
                 help="Say more on stderr: the details of each step."),
    click.Option(["--quiet", "-q"], is_flag=True, expose_value=False, is_eager=True, callback=_verbosity(log.QUIET),
                 help="Only warnings and errors on stderr: no notes, no progress line."),
)

for _command in (simulate, run, emulate, report, urdf, ports, scan, setup, check, jog, bench, sweep, tune):
    _command.params.extend(VERBOSITY)
    cli.add_command(_command)


def main(argv: list[str] | None = None) -> None:
    """Entry point: one line and a non-zero exit for anything a user can fix."""
    say = log.get()
    try:
        cli.main(args=argv, prog_name="mobets", standalone_mode=False)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        e.show()
        sys.exit(EXIT_BAD_INPUT)
    except click.exceptions.Abort:  # click's name for a KeyboardInterrupt inside a command
        say.warning("mobets: interrupted", extra={"raw": True})
        sys.exit(EXIT_INTERRUPTED)
    except ConfigError as e:
        for line in str(e).splitlines():
            say.error(line)
        sys.exit(EXIT_BAD_INPUT)
    except NotReady as e:
        say.error(str(e), extra={"label": "not ready"})
        sys.exit(Exit.NOT_READY)
    except BAD_INPUT_ERRORS as e:
        say.error(str(e))
        sys.exit(EXIT_BAD_INPUT)
    except DEVICE_ERRORS as e:
        say.error(str(e))
        sys.exit(Exit.LOOP_ERROR)
    except KeyboardInterrupt:
        say.warning("mobets: interrupted", extra={"raw": True})
        sys.exit(EXIT_INTERRUPTED)
    except Exception as e:  # a bug: say so in one line unless asked for the traceback
        if os.environ.get("MOBETS_DEBUG"):
            raise
        say.error(f"{type(e).__name__}: {e} (set MOBETS_DEBUG=1 for the traceback)", extra={"label": "internal error"})
        sys.exit(EXIT_FAILURE)


def console_main() -> None:
    """The `mobets` script: main(), and an exit without the last garbage collection
    (core/process_exit.py). Not main(): a test calls that in a process that goes on."""
    try:
        main()
    finally:
        skip_final_collection()
