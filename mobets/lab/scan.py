"""`mobets scan`: every Dynamixel servo on a port, at every baud and protocol asked for.

Protocol 2.0 asks all IDs at once (a broadcast Ping: each servo answers with its model
number and firmware, in ID order; the SDK waits the window of 252 answers, ~0.8 s at
1 Mbps). Protocol 1.0 has no such answer (every servo would reply at once), so each ID is
pinged in turn, each wait bounded by the link's own timeout (wire time, latency, return
delay: a few ms on a pty or a 1 ms FTDI, not the SDK's fixed 34 ms), and the firmware
version read from each servo that answered.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable, Iterable, Sequence

from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.tables import model_name

# The factory rate first, then the ones a lab sets; --baud all adds every Dynamixel rate.
DEFAULT_BAUDS = (57_600, 1_000_000, 115_200, 2_000_000, 3_000_000, 4_000_000)
ALL_BAUDS = (9_600, 57_600, 115_200, 200_000, 250_000, 400_000, 500_000, 1_000_000, 2_000_000, 2_250_000,
             3_000_000, 4_000_000, 4_500_000)
MAX_ID = 252
FIRMWARE_VERSION_ADDRESS = 2  # "Firmware Version", 1 byte, on both protocols' tables
FIRMWARE_TRIES = 3


@dataclass(frozen=True)
class FoundServo:
    id: int
    model_number: int
    firmware: int | None
    baud: int
    protocol: int

    @property
    def model_name(self) -> str:
        return model_name(self.model_number)

    def as_dict(self) -> dict:
        return asdict(self) | {"model_name": self.model_name}


@dataclass(frozen=True)
class ScanStep:
    """Progress: where the scan is, for a line on stderr."""

    protocol: int
    baud: int
    done: int  # IDs asked at this (protocol, baud)
    total: int
    found: int  # servos found so far, everywhere


def parse_ids(text: str) -> tuple[int, ...]:
    """'0-252', '1,2,3' or '1-3,10': the IDs, sorted, each in 0..252."""
    ids: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        first, dash, last = part.partition("-")
        try:
            lo, hi = int(first), int(last) if dash else int(first)
        except ValueError:
            raise ValueError(f"--ids {text!r}: give IDs and ranges, e.g. 1-3,10") from None
        if not 0 <= lo <= hi <= MAX_ID:
            raise ValueError(f"--ids {text!r}: IDs are 0..{MAX_ID}, each range low-high")
        ids.update(range(lo, hi + 1))
    if not ids:
        raise ValueError(f"--ids {text!r}: no ID given")
    return tuple(sorted(ids))


def parse_bauds(text: str) -> tuple[int, ...]:
    if text.strip() == "all":
        return ALL_BAUDS
    try:
        bauds = tuple(dict.fromkeys(int(b) for b in text.split(",") if b.strip()))
    except ValueError:
        raise ValueError(f"--baud {text!r}: give rates in bit/s, e.g. 57600,1000000, or all") from None
    if not bauds or any(b <= 0 for b in bauds):
        raise ValueError(f"--baud {text!r}: give rates in bit/s, e.g. 57600,1000000, or all")
    return bauds


def scan(url: str, protocols: Sequence[int] = (2, 1), bauds: Sequence[int] = DEFAULT_BAUDS,
         ids: Iterable[int] = range(MAX_ID + 1), progress: Callable[[ScanStep], None] | None = None) -> list[FoundServo]:
    """Every servo that answers on the port at url, sorted by protocol, baud and ID."""
    wanted = tuple(ids)
    found: list[FoundServo] = []
    for protocol in protocols:
        # a port per protocol: its framer (how a status is cut from the stream) is the protocol's
        port = TransportPortHandler.from_url(url, bauds[0], float(protocol))
        handler = PacketHandler(float(protocol))
        ask = _broadcast_ping if protocol == 2 else _ping_each
        try:
            port.openPort()
            for baud in bauds:
                if not port.setBaudRate(baud):
                    continue  # a rate this adapter cannot run
                for step in ask(port, handler, baud, wanted, found):
                    if progress is not None:
                        progress(ScanStep(protocol, baud, step, len(wanted), len(found)))
        finally:
            port.closePort()
    return found


def _broadcast_ping(port, handler, baud: int, ids: tuple[int, ...], found: list[FoundServo]):
    answers, result = handler.broadcastPing(port)
    if result == COMM_SUCCESS or answers:
        wanted = set(ids)
        found += [FoundServo(i, model, firmware, baud, 2) for i, (model, firmware) in sorted(answers.items())
                  if i in wanted]
    yield len(ids)


def _firmware(port, handler, servo_id: int) -> int | None:
    """The firmware of a servo that has just answered its ping, asked again if a reply is
    lost (a loaded machine: CI once saw one read fail with its ping answered), or None."""
    for _ in range(FIRMWARE_TRIES):
        firmware, result, _ = handler.read1ByteTxRx(port, servo_id, FIRMWARE_VERSION_ADDRESS)
        if result == COMM_SUCCESS:
            return firmware
    return None


def _ping_each(port, handler, baud: int, ids: tuple[int, ...], found: list[FoundServo]):
    for n, servo_id in enumerate(ids, 1):
        model, result, _ = handler.ping(port, servo_id)
        if result == COMM_SUCCESS:
            found.append(FoundServo(servo_id, model, _firmware(port, handler, servo_id), baud, 1))
        if n % 16 == 0 or n == len(ids):
            yield n


def describe(found: Sequence[FoundServo]) -> list[str]:
    lines = [f"{'ID':>3}  {'model':<24} {'firmware':>8}  {'baud':>8}  protocol"]
    lines += [f"{s.id:>3}  {f'{s.model_number} {s.model_name}':<24} {s.firmware if s.firmware is not None else '?':>8}"
              f"  {s.baud:>8}  {s.protocol}.0" for s in found]
    return lines
