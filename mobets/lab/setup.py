"""`mobets setup`: give one servo its ID, baud, return delay, operating mode, current limit
and (Protocol 2.0) Bus Watchdog, each written, then read back and compared.

The plan (what each register is, and what it will be) is worked out first from reads, so
that the command can show it and ask before it writes. Torque goes off first: a servo
refuses EEPROM writes with torque on. ID and baud go last, in that order, since after each
the servo answers at a new address or rate; every value is read back at the servo's new
ID and baud, and a value that reads back otherwise is a failure, not a warning.
"""

from __future__ import annotations

from dataclasses import dataclass

from mobets.drivers.dynamixel.baud import baud_bps, baud_code
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.tables import P2_OPERATING_MODES
from mobets.drivers.dynamixel.transactions import Transactions
from mobets.exits import NotReady

RDT_UNIT_US = 2  # Return Delay Time: 2 us per unit
P2_MODES = P2_OPERATING_MODES
P2_CURRENT_UNIT_A = 0.00336
BUS_WATCHDOG_UNIT_MS = 20
LAST = ("ID", "Baud Rate")  # written after the rest: the servo moves to its new address and rate


@dataclass(frozen=True)
class Wanted:
    """What the user asked for; None leaves a register as it is."""

    id: int | None = None
    baud: int | None = None
    return_delay_us: int | None = None
    mode: str | None = None  # a P2_MODES name (Protocol 2.0 only)
    current_limit_a: float | None = None  # Protocol 2.0 only
    bus_watchdog_ms: int | None = None  # Protocol 2.0 only; RAM: it lasts until power-off

    def registers(self, protocol: int) -> dict[str, int]:
        """{register: raw value}; ValueError for what this firmware has not, or cannot take."""
        wanted: dict[str, int] = {}
        if self.return_delay_us is not None:
            wanted["Return Delay Time"] = _in(self.return_delay_us // RDT_UNIT_US, 0, 254, "--return-delay-us 0..508")
        p2_only = {"--mode": self.mode, "--current-limit-a": self.current_limit_a,
                   "--bus-watchdog-ms": self.bus_watchdog_ms}
        if protocol == 1 and any(v is not None for v in p2_only.values()):
            given = [k for k, v in p2_only.items() if v is not None]
            raise ValueError(f"{', '.join(given)}: the Protocol 1.0 firmware has no such register")
        if self.mode is not None:
            wanted["Operating Mode"] = P2_MODES[self.mode]
        if self.current_limit_a is not None:
            wanted["Current Limit"] = _in(round(self.current_limit_a / P2_CURRENT_UNIT_A), 0, 1941,
                                          "--current-limit-a 0..6.5")
        if self.bus_watchdog_ms is not None:
            wanted["Bus Watchdog"] = _in(-(-self.bus_watchdog_ms // BUS_WATCHDOG_UNIT_MS), 0, 127,
                                         "--bus-watchdog-ms 0..2540")
        if self.id is not None:
            wanted["ID"] = _in(self.id, 0, 252, "--new-id 0..252")
        if self.baud is not None:
            wanted["Baud Rate"] = baud_code(protocol, self.baud)
        return wanted


def _in(value: int, lo: int, hi: int, rule: str) -> int:
    if not lo <= value <= hi:
        raise ValueError(f"{rule}")
    return value


@dataclass(frozen=True)
class Change:
    register: str
    now: int
    then: int

    def shown(self, protocol: int) -> str:
        return f"{self.register}: {_human(self.register, self.now, protocol)} -> {_human(self.register, self.then, protocol)}"


def _human(register: str, raw: int, protocol: int) -> str:
    if register == "Baud Rate":
        return f"{baud_bps(protocol, raw)} bps"
    if register == "Return Delay Time":
        return f"{raw * RDT_UNIT_US} us"
    if register == "Operating Mode":
        return next((f"{name} ({v})" for name, v in P2_MODES.items() if v == raw), str(raw))
    if register == "Current Limit":
        return f"{raw * P2_CURRENT_UNIT_A:.2f} A"
    if register == "Bus Watchdog":
        return f"{raw * BUS_WATCHDOG_UNIT_MS} ms" if raw > 0 else ("off" if raw == 0 else "tripped")
    return str(raw)


class ServoSetup:
    """One servo at (port, protocol, baud, id): plan() reads, apply() writes and verifies."""

    def __init__(self, url: str, protocol: int, baud: int, servo_id: int):
        self.url, self.protocol, self.baud, self.id = url, protocol, baud, servo_id
        self.port = TransportPortHandler.from_url(url, baud, float(protocol))
        self.port.openPort()
        self.tx = Transactions(self.port, protocol, {}, retries=3, retry_budget_s=0.5)

    def close(self) -> None:
        self.port.closePort()

    def plan(self, wanted: Wanted) -> list[Change]:
        self.tx.ping(self.id)  # CommunicationError (exit 4) names the servo that did not answer
        registers = wanted.registers(self.protocol)
        changes = [Change(name, self.tx.read(self.id, name, "setup"), value) for name, value in registers.items()]
        return [c for c in changes if c.now != c.then]

    def apply(self, changes: list[Change]) -> list[str]:
        """Write each change, the ID and baud last; read each back where the servo now is."""
        if not changes:
            return []
        self.tx.write(self.id, "Torque Enable", 0, "setup")
        ordered = sorted(changes, key=lambda c: LAST.index(c.register) if c.register in LAST else -1)
        for c in ordered:
            self.tx.write(self.id, c.register, c.then, "setup")
            if c.register == "ID":
                self.id = c.then
            elif c.register == "Baud Rate":
                self.baud = baud_bps(self.protocol, c.then)
                self.port.setBaudRate(self.baud)
        return self._verify(ordered)

    def _verify(self, changes: list[Change]) -> list[str]:
        wrong = []
        for c in changes:
            got = self.tx.read(self.id, c.register, "setup: read back")
            if got != c.then:
                wrong.append(f"{c.register} reads back {_human(c.register, got, self.protocol)}, "
                             f"not {_human(c.register, c.then, self.protocol)}")
        if wrong:
            raise NotReady(f"servo {self.id} on {self.url}: " + "; ".join(wrong))
        return [f"{c.shown(self.protocol)}: written, read back" for c in changes]
