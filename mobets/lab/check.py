"""`mobets check`: everything `mobets run` will need, one line each, OK / WARN / FAIL.

Read-only: it pings and reads, and never writes a register, so it neither moves a motor
nor changes a setting (what `run` sets at configure, a WARN here says it will). On the
servos: present, the expected model, its firmware, the settings `run` relies on (return
delay, operating mode, the current limit), the supply and temperature against the
servo's own limits, no hardware error, and the angle it stands at inside the configured
joint limits (a zero offset or direction that is wrong shows there first). On the wheel
boards: each one's heartbeat (state, faults, protocol version). On Protocol 2.0 a
broadcast ping finds servos the configuration does not name.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import IntEnum
from collections.abc import Callable, Mapping

from dynamixel_sdk import PacketHandler

from mobets.core.config import MobetsConfig
from mobets.drivers.dynamixel.errors import CommunicationError, DynamixelError
from mobets.drivers.dynamixel.mx64 import SETUP_RETRIES
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.tables import MODEL_NUMBER, hardware_names, model_name, p1_error_names
from mobets.drivers.dynamixel.transactions import Transactions
from mobets.drivers.transport import TransportError, ftdi_latency_warning, read_latency_timer

LOW_SUPPLY_V = 11.0  # a 3S pack near empty: the servos still run, their stall torque drops
HOT_MARGIN_C = 10  # this close to the Temperature Limit, the next minutes of load shut it down
P2_CURRENT_MODE = 0


class Level(IntEnum):
    OK = 0
    WARN = 1
    FAIL = 2


@dataclass(frozen=True)
class Finding:
    subject: str  # "port", "servo 2 (joint 2)", "right wheel board", "configuration"
    item: str  # what was looked at: "model", "supply"
    level: Level
    detail: str
    fix: str = ""

    def as_dict(self) -> dict:
        return asdict(self) | {"level": self.level.name}


def ok(subject: str, item: str, detail: str) -> Finding:
    return Finding(subject, item, Level.OK, detail)


def warn(subject: str, item: str, detail: str, fix: str = "") -> Finding:
    return Finding(subject, item, Level.WARN, detail, fix)


def fail(subject: str, item: str, detail: str, fix: str = "") -> Finding:
    return Finding(subject, item, Level.FAIL, detail, fix)


def worst(findings: list[Finding]) -> Level:
    return max((f.level for f in findings), default=Level.OK)


# --- the port ------------------------------------------------------------------------------


def check_port(url: str, cfg: MobetsConfig) -> tuple[TransportPortHandler | None, list[Finding]]:
    bus = cfg.dynamixel
    port = TransportPortHandler.from_url(url, bus.baud, float(bus.protocol))
    try:
        port.openPort()
    except TransportError as e:
        return None, [fail("port", "opens", str(e))]
    found = [ok("port", "opens", f"{url} at {bus.baud} bps, Protocol {bus.protocol}.0")]
    ms = read_latency_timer(url)
    if ms is None:
        found.append(ok("port", "latency timer", "not an FTDI adapter"))
    elif ms == 1:
        found.append(ok("port", "latency timer", "1 ms"))
    else:
        found.append(warn("port", "latency timer", f"{ms} ms: each reply waits up to {ms} ms",
                          ftdi_latency_warning(url).split("; ", 1)[1]))
    return port, found


# --- the servos ----------------------------------------------------------------------------


# Every register a check reads, per protocol: fetched in one READ.
CHECKED: Mapping[int, tuple[str, ...]] = {
    2: ("Model Number", "Firmware Version", "Return Delay Time", "Operating Mode", "Current Limit",
        "Present Input Voltage", "Min Voltage Limit", "Max Voltage Limit", "Present Temperature",
        "Temperature Limit", "Hardware Error Status", "Present Position"),
    1: ("Model Number", "Firmware Version", "Return Delay Time", "Max Torque", "Present Voltage",
        "Min Voltage Limit", "Max Voltage Limit", "Present Temperature", "Temperature Limit", "Present Position"),
}


class _ServoReader:
    """One servo's registers, read through the drivers' transactions (retries included):
    every one the check needs in one READ, so that no late reply to one read is taken for
    another's (on a machine that stalls, a dozen reads of 1- and 2-byte registers gave a
    check "Current Limit is 0" and a temperature read as hardware errors); a register the
    block did not bring is read alone."""

    def __init__(self, tx: Transactions, sid: int):
        self.tx, self.sid = tx, sid
        self._block: dict[str, int] | None = None

    def __call__(self, name: str) -> int | None:
        if self._block is None:
            try:
                self._block, _ = self.tx.read_block(self.sid, CHECKED[self.tx.protocol], "check")
            except CommunicationError:
                self._block = {}
        if name in self._block:
            return self._block[name]
        try:
            value, _ = self.tx.read_status(self.sid, name, "check")
        except CommunicationError:
            return None
        return value


def check_servo(tx: Transactions, sid: int, k: int, cfg: MobetsConfig) -> list[Finding]:
    """Servo sid, on the arm's joint k (0-based)."""
    who = tx.label(sid)
    try:
        model, error = tx.ping(sid)
    except CommunicationError:
        return [fail(who, "present", f"no answer to a Protocol {tx.protocol}.0 ping at {tx.port.getBaudRate()} bps",
                     f"`mobets scan --port {tx.port.getPortName()} --baud all` finds it if its ID, baud or "
                     "protocol is another")]
    read = _ServoReader(tx, sid)
    model = model if model is not None else read("Model Number")
    expected, other = MODEL_NUMBER[tx.protocol], 3 - tx.protocol
    if model != expected:
        fix = f"set [dynamixel] protocol = {other}" if model == MODEL_NUMBER[other] else "fit an MX-64 here"
        return [ok(who, "present", "answers a ping"),
                fail(who, "model", f"{model_name(model) if model is not None else 'unknown'} (model {model}); "
                                   f"expected {model_name(expected)} (model {expected})", fix)]
    found = [ok(who, "present", f"{model_name(model)}, firmware {read('Firmware Version')}")]
    found += _settings(who, read, tx.protocol)
    found += _health(who, read, tx.protocol, error)
    found.append(_posture(who, read("Present Position"), k, cfg))
    return found


def _settings(who: str, read: Callable[[str], int | None], protocol: int) -> list[Finding]:
    found = []
    delay = read("Return Delay Time")
    found.append(ok(who, "return delay", "0 us") if delay == 0 else
                 warn(who, "return delay", f"{2 * delay if delay is not None else '?'} us per reply",
                      "run sets 0 at configure; `mobets setup` stores it"))
    if protocol == 2:
        mode = read("Operating Mode")
        found.append(ok(who, "operating mode", "current") if mode == P2_CURRENT_MODE else
                     warn(who, "operating mode", f"mode {mode}, not current (0)", "run sets current mode at configure"))
    limit_name = "Current Limit" if protocol == 2 else "Max Torque"
    limit = read(limit_name)
    found.append(fail(who, "torque limit", f"{limit_name} is 0: it can make no torque", f"set {limit_name} above 0")
                 if not limit else ok(who, "torque limit", f"{limit_name} {limit}"))
    return found


def _health(who: str, read: Callable[[str], int | None], protocol: int, ping_error: int) -> list[Finding]:
    found = []
    volts = read("Present Input Voltage" if protocol == 2 else "Present Voltage")
    lo, hi = read("Min Voltage Limit"), read("Max Voltage Limit")
    if volts is None or lo is None or hi is None:
        found.append(warn(who, "supply", "could not be read"))
    elif not lo <= volts <= hi:
        found.append(fail(who, "supply", f"{volts / 10:.1f} V, outside its limits {lo / 10:.1f}-{hi / 10:.1f} V",
                          "check the supply: the servo shuts its motor down outside them"))
    elif volts / 10 < LOW_SUPPLY_V:
        found.append(warn(who, "supply", f"{volts / 10:.1f} V, low (under {LOW_SUPPLY_V:g} V)", "charge the battery"))
    else:
        found.append(ok(who, "supply", f"{volts / 10:.1f} V"))
    temp, temp_limit = read("Present Temperature"), read("Temperature Limit")
    if temp is not None and temp_limit is not None and temp >= temp_limit - HOT_MARGIN_C:
        level = fail if temp >= temp_limit else warn
        found.append(level(who, "temperature", f"{temp} C, its limit {temp_limit} C", "let it cool"))
    else:
        found.append(ok(who, "temperature", f"{temp} C" if temp is not None else "not read"))
    bits = read("Hardware Error Status") if protocol == 2 else ping_error
    names = hardware_names(bits) if protocol == 2 and bits else p1_error_names(bits) if bits else []
    found.append(fail(who, "hardware error", ", ".join(names), "find the cause; run reboots it at configure")
                 if names else ok(who, "hardware error", "none"))
    return found


def _posture(who: str, position: int | None, k: int, cfg: MobetsConfig) -> Finding:
    if position is None:
        return warn(who, "posture", "Present Position could not be read")
    bus, arm = cfg.dynamixel, cfg.robot.arm
    angle = bus.directions[k] * (position - bus.zero_counts[k]) * 2 * math.pi / cfg.actuators.arm.counts_per_rev
    lo, hi = arm.lower_limits_rad[k], arm.upper_limits_rad[k]
    if lo <= angle <= hi:
        return ok(who, "posture", f"{angle:+.3f} rad, inside [{lo:g}, {hi:g}]")
    return warn(who, "posture", f"{angle:+.3f} rad from position {position}: outside [{lo:g}, {hi:g}]",
                "move the joint inside its limits, or check its zero_counts and directions in [dynamixel]")


def check_bus(port: TransportPortHandler, cfg: MobetsConfig) -> list[Finding]:
    bus = cfg.dynamixel
    # A check keeps no deadline: as patient with a lost reply as configure is.
    tx = Transactions(port, bus.protocol, {sid: k + 1 for k, sid in enumerate(bus.ids)},  # the arm's joints 1..3
                      retries=SETUP_RETRIES, retry_budget_s=math.inf)
    found = []
    for k, sid in enumerate(bus.ids):
        try:
            found += check_servo(tx, sid, k, cfg)
        except DynamixelError as e:
            found.append(fail(tx.label(sid), "answers", str(e)))
    return found + _strangers(port, cfg)


def _strangers(port: TransportPortHandler, cfg: MobetsConfig) -> list[Finding]:
    """Protocol 2.0: servos on the bus that the configuration does not name."""
    if cfg.dynamixel.protocol != 2:
        return []
    answers, _ = PacketHandler(2.0).broadcastPing(port)
    others = sorted(set(answers) - set(cfg.dynamixel.ids))
    return [warn(f"servo {sid}", "not configured", f"{model_name(answers[sid][0])} answers on the bus",
                 "it is not in [dynamixel] ids: run leaves it alone; give it another ID if it clashes")
            for sid in others]


# --- the wheel boards ----------------------------------------------------------------------


def check_boards(can_spec: str, cfg: MobetsConfig) -> list[Finding]:
    import can

    from mobets.drivers.wheels.can_io import open_can_bus
    from mobets.drivers.wheels.client import BusSettings, WheelBoards
    from mobets.drivers.wheels.errors import BoardMissing, ProtocolMismatch
    from mobets.drivers.wheels.frames import Fault

    interface, _, channel = can_spec.partition(":")
    try:
        bus = open_can_bus(interface, channel, cfg.can.bitrate)
    except (can.CanError, OSError, ValueError, ImportError) as e:
        return [fail("wheel boards", "bus opens", f"--can {can_spec}: {e}", "check the interface name and the device")]
    right, left = cfg.can.nodes
    try:
        boards = WheelBoards(bus, cfg.actuators.wheel, BusSettings(right_node=right, left_node=left))
        found = [ok("wheel boards", "bus opens", f"{can_spec} at {cfg.can.bitrate} bit/s")]
        try:
            beats = boards.configure()
        except BoardMissing as e:
            beats = dict(boards.heartbeats)
            found += [fail(f"{side} wheel board", "present", str(e), "check its power, its node ID and the bitrate")
                      for side in e.sides]
        except ProtocolMismatch as e:
            return found + [fail("wheel boards", "protocol", str(e), "flash the boards' firmware this mobets speaks")]
        for side, beat in beats.items():
            who = f"{side} wheel board"
            found.append(ok(who, "present", f"node {beat.node}, {beat.state.name.lower()}, protocol "
                                            f"{beat.protocol_version}, up {beat.uptime_ms / 1000:.1f} s"))
            latched = beat.faults & ~Fault.WATCHDOG
            if latched:
                found.append(fail(who, "faults", beat.faults.name, "check the motor, its wiring and supply; "
                                                                   "power-cycle the board"))
            elif beat.faults:
                found.append(warn(who, "faults", "WATCHDOG latched (the last session stopped without disabling)",
                                  "run clears it at start"))
            else:
                found.append(ok(who, "faults", "none"))
        return found
    finally:
        bus.shutdown()


# --- all of it -----------------------------------------------------------------------------


def run_check(cfg: MobetsConfig, port_url: str, can_spec: str | None, config_source: str) -> list[Finding]:
    found = [ok("configuration", "valid", config_source)]
    port, opened = check_port(port_url, cfg)
    found += opened
    if port is not None:
        try:
            found += check_bus(port, cfg)
        finally:
            port.closePort()
    if can_spec is not None:
        found += check_boards(can_spec, cfg)
    return found


def describe(findings: list[Finding]) -> list[str]:
    width = max((len(f.subject) for f in findings), default=0)
    lines = [f"{f.level.name:<4}  {f.subject:<{width}}  {f.item}: {f.detail}" + (f"; fix: {f.fix}" if f.fix else "")
             for f in findings]
    counts = {level: sum(f.level is level for f in findings) for level in Level}
    lines.append(f"{counts[Level.OK]} OK, {counts[Level.WARN]} WARN, {counts[Level.FAIL]} FAIL")
    return lines
