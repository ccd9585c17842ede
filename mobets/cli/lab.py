"""The lab commands: ports, scan, check, bench (mobets/lab/ does the work)."""

from __future__ import annotations

import contextlib
import json
import sys
import tempfile
from pathlib import Path

import click

from mobets import log
from mobets.cli.options import config_option, set_option
from mobets.core.config import DEFAULT_CONFIG, load_config
from mobets.exits import NotReady
from mobets.firmware_mock.servo_variants import SERVO_HELP
from mobets.lab.scan import DEFAULT_BAUDS

JOG_JOINTS = ("R", "L", "1", "2", "3")  # mobets.lab.jog.JOINTS, without loading the model to list them
from mobets.drivers.dynamixel.tables import P2_OPERATING_MODES as P2_MODES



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

    def __init__(self):
        self.enabled = not log.quiet() and sys.stderr.isatty()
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
def _robot_or_emulator(config_path, overrides, port, can_spec, emulate: bool, servos=(), lockstep: bool = True):
    """(servos' port, wheel bus spec): the robot's as given, or those of a `mobets emulate`
    started here (a process of its own, as the robot is) and stopped after: in lock-step
    (nothing moves unless a command drives it), or in real time where the link's time is
    what is measured."""
    if not emulate:
        yield port, can_spec
        return
    from mobets.emulation import EmulationRequest
    from mobets.run.emulator_process import EmulatorProcess

    # the robot on a bench: friction and the model's errors, nothing pushing it
    request = EmulationRequest(config_path=config_path, scenario_path=DEFAULT_CONFIG.parent / "scenarios" / "lab.toml",
                               overrides=tuple(overrides), servos=tuple(servos), lockstep=lockstep)
    with tempfile.TemporaryDirectory(prefix="mobets-emulate-") as folder:
        emulator = EmulatorProcess(request, 0.0, Path(folder))
        try:
            ports = emulator.wait_ready()
            yield ports["dynamixel"], f"slcan:{ports['can']}"
        finally:
            emulator.stop()


def _need_robot_or_emulator(emulate: bool, port, can_spec) -> None:
    """bench and jog drive both buses: the emulator, or the robot's two ports."""
    if emulate == (port is not None):
        raise click.UsageError("give exactly one of --emulate or --port DEV (with --can)")
    if port is not None and can_spec is None:
        raise click.UsageError("--port needs --can IFACE:CHANNEL for the wheel boards, e.g. --can slcan:/dev/ttyACM0")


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
def scan(port: str, protocol: str, bauds: str, ids: str, as_json: bool) -> None:
    """Find every Dynamixel servo on PORT. Exit 6 when none answers."""
    from mobets.lab.scan import describe, parse_bauds, parse_ids, scan as scan_port

    rates, wanted = _parsed(parse_bauds, bauds), _parsed(parse_ids, ids)
    protocols = (2, 1) if protocol == "both" else (int(protocol),)
    progress = Progress()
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
    with _robot_or_emulator(config_path, overrides, port, can_spec, emulate, servos) as (port, can_spec):
        findings = run_check(cfg, port, can_spec, source)
    click.echo(json.dumps([f.as_dict() for f in findings], indent=2) if as_json else "\n".join(describe(findings)))
    if worst(findings) is Level.FAIL:
        failed = [f"{f.subject} {f.item}" for f in findings if f.level is Level.FAIL]
        raise NotReady(f"{len(failed)} check(s) failed: {', '.join(failed)}")


@click.command(short_help="Time run's bus cycle against the bytes-on-wire limit.")
@config_option
@click.option("--port", default=None, metavar="DEV|URL", help="The servos' port, e.g. /dev/ttyUSB0.")
@click.option("--can", "can_spec", default=None, metavar="IFACE:CHANNEL",
              help="The wheel boards' bus, e.g. slcan:/dev/ttyACM0.")
@click.option("--emulate", is_flag=True, help="Bench the emulated robot's link (started and stopped here, in real time).")
@click.option("--cycles", type=click.IntRange(min=10), default=1000, show_default=True, help="Cycles to time.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object on stdout, for scripts.")
@set_option
def bench(config_path, port, can_spec, emulate, cycles, as_json, overrides) -> None:
    """The bus cycle `mobets run` makes every period (zero setpoints: the motors are enabled
    but drive nothing, and are off at the end), CYCLES times: p50/p99 against the wire
    limit at the configured baud, the failed cycles, retries and timeouts."""
    from mobets.lab.bench import bench_bus, describe

    _need_robot_or_emulator(emulate, port, can_spec)
    cfg = load_config(config_path, overrides)
    progress = Progress()
    with _robot_or_emulator(config_path, overrides, port, can_spec, emulate, lockstep=False) as (port, can_spec):
        try:
            result = bench_bus(cfg, port, can_spec, cycles, lambda k: progress.say(f"bench: {k}/{cycles} cycles"))
        finally:
            progress.done()
    click.echo(json.dumps(result.as_dict(), indent=2) if as_json else "\n".join(describe(result)))


@click.command(short_help="Give one servo its ID, baud, return delay, mode, limits; written and read back.")
@config_option
@click.option("--port", required=True, metavar="DEV|URL", help="The servos' port, e.g. /dev/ttyUSB0.")
@click.option("--protocol", type=click.Choice(["1", "2"]), default=None,
              help="The servo's firmware [default: dynamixel.protocol].")
@click.option("--baud", type=click.IntRange(min=1), default=None, help="Its baud now [default: dynamixel.baud].")
@click.option("--id", "servo_id", type=click.IntRange(0, 252), required=True, help="Its ID now (`mobets scan` finds it).")
@click.option("--from-config", "joint", type=click.IntRange(1, 3), default=None, metavar="JOINT",
              help="Everything run expects of the servo on arm joint JOINT (1-3): its ID and baud from "
                   "[dynamixel], return delay 0 and, on 2.0, current mode, the current limit and the Bus Watchdog.")
@click.option("--new-id", type=int, default=None, help="The ID to give it.")
@click.option("--new-baud", type=int, default=None, help="The baud to give it, in bit/s.")
@click.option("--return-delay-us", type=int, default=None, help="Return Delay Time, us (2 us steps).")
@click.option("--mode", type=click.Choice(sorted(P2_MODES)), default=None, help="Operating Mode (Protocol 2.0).")
@click.option("--current-limit-a", type=float, default=None, help="Current Limit, A (Protocol 2.0).")
@click.option("--bus-watchdog-ms", type=int, default=None,
              help="Bus Watchdog, ms in 20 ms steps (Protocol 2.0; in RAM: until power-off).")
@click.option("--yes", is_flag=True, help="Write without asking (for scripts).")
@set_option
def setup(config_path, port, protocol, baud, servo_id, joint, new_id, new_baud, return_delay_us, mode,
          current_limit_a, bus_watchdog_ms, yes, overrides) -> None:
    """Show what would change on servo --id, ask, write it (EEPROM: torque goes off first),
    and read every value back. Exit 6 when a value reads back otherwise."""
    from mobets.lab.setup import ServoSetup, Wanted

    cfg = load_config(config_path, overrides)
    protocol = int(protocol) if protocol else cfg.dynamixel.protocol
    flags = Wanted(new_id, new_baud, return_delay_us, mode, current_limit_a, bus_watchdog_ms)
    wanted = _from_config(cfg, joint, protocol, flags) if joint is not None else flags
    if wanted == Wanted():
        raise click.UsageError("nothing to set: give --from-config JOINT or one of --new-id, --new-baud, "
                               "--return-delay-us, --mode, --current-limit-a, --bus-watchdog-ms")
    try:
        wanted.registers(protocol)
    except ValueError as e:
        raise click.BadParameter(str(e)) from None
    servo = ServoSetup(port, protocol, baud or cfg.dynamixel.baud, servo_id)
    try:
        changes = servo.plan(wanted)
        where = f"servo {servo_id} on {port} (Protocol {protocol}.0 at {servo.baud} bps)"
        if not changes:
            click.echo(f"{where}: already set; nothing to write")
            return
        click.echo(f"{where}:\n" + "\n".join(f"  {c.shown(protocol)}" for c in changes))
        if not yes:
            if not sys.stdin.isatty():
                raise click.UsageError("not at a terminal to ask: give --yes to write these")
            if not click.confirm("Write these to the servo?", default=False):
                click.echo("nothing written")
                return
        for line in servo.apply(changes):
            click.echo(f"  {line}")
    finally:
        servo.close()


def _from_config(cfg, joint: int, protocol: int, flags):
    """What run expects of the servo on arm joint `joint`; a flag given wins."""
    from mobets.lab.setup import Wanted

    bus = cfg.dynamixel
    p2 = protocol == 2
    base = Wanted(id=bus.ids[joint - 1], baud=bus.baud, return_delay_us=0, mode="current" if p2 else None,
                  current_limit_a=cfg.actuators.arm.current_limit_a if p2 else None,
                  bus_watchdog_ms=bus.bus_watchdog_ms if p2 and bus.bus_watchdog_ms > 0 else None)
    given = {k: v for k, v in vars(flags).items() if v is not None}
    return Wanted(**{**vars(base), **given})


@click.command(short_help="Move one joint (arm or wheel) to a target, slowly, then switch every motor off.")
@click.argument("joint", type=click.Choice(JOG_JOINTS))
@config_option
@click.option("--to", "to_rad", type=float, default=None, help="The target angle, rad (an arm joint's, inside its limits).")
@click.option("--by", "by_rad", type=float, default=None, help="Or a move from where it stands, rad.")
@click.option("--speed", "speed_rad_s", type=click.FloatRange(min=0.01, max=2.0), default=0.3, show_default=True,
              help="The profile's peak speed, rad/s.")
@click.option("--torque-fraction", type=click.FloatRange(min=0.05, max=1.0), default=0.3, show_default=True,
              help="Of each joint's torque limit, the most the jog uses.")
@click.option("--port", default=None, metavar="DEV|URL", help="The servos' port, e.g. /dev/ttyUSB0.")
@click.option("--can", "can_spec", default=None, metavar="IFACE:CHANNEL", help="The wheel boards' bus.")
@click.option("--emulate", is_flag=True, help="Jog the emulated robot (started and stopped here, in real time).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object on stdout, for scripts.")
@set_option
def jog(joint, config_path, to_rad, by_rad, speed_rad_s, torque_fraction, port, can_spec, emulate, as_json,
        overrides) -> None:
    """Move JOINT (R, L: the wheels; 1, 2, 3: the arm's) to --to or --by on a smooth profile,
    holding the others where they stand, at a low torque limit; every motor off at the end
    and on every way out. A wheel turning moves the robot: give it room. Exit 6 when the
    joint ends more than one encoder count off its target."""
    from mobets.lab.jog import JogRequest, describe, jog as jog_joint

    if (to_rad is None) == (by_rad is None):
        raise click.UsageError("give exactly one of --to RAD or --by RAD")
    if joint in ("R", "L") and to_rad is not None:
        raise click.UsageError("a wheel turns without end: give it --by RAD")
    _need_robot_or_emulator(emulate, port, can_spec)
    cfg = load_config(config_path, overrides)
    request = JogRequest(joint, to_rad, by_rad, speed_rad_s, torque_fraction)
    progress = Progress()
    with _robot_or_emulator(config_path, overrides, port, can_spec, emulate, lockstep=False) as (port, can_spec):
        try:
            result = jog_joint(cfg, port, can_spec, request, lambda t, q: progress.say(f"jog: {t:.1f} s, {q:+.4f} rad"))
        except ValueError as e:  # a target outside the joint's limits: refused before anything moved
            raise click.BadParameter(str(e)) from None
        finally:
            progress.done()
    click.echo(json.dumps(result.as_dict(), indent=2) if as_json else describe(result))
    if not result.arrived:
        raise NotReady(f"joint {joint} ended {result.error_counts:.1f} counts off its target "
                       f"{result.target_rad:+.4f} rad after {result.seconds:.1f} s")
