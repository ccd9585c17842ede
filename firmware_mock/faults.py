"""Fault injection, per bus or device and per time window.

A fault is given as `KIND:key=value,...`, for example
    drop:bus=dynamixel,p=0.5,from=2,to=3     replies lost with probability p
    corrupt:bus=can,p=0.01                   one byte of a reply flipped
    delay:bus=dynamixel,ms=5                 replies late by 5 ms
    noise:bus=dynamixel,p=0.001              random bytes injected into replies, per byte
    silent:id=2,from=4                       servo 2 stops answering (unplugged) 4 s into the run
    hwerror:id=3,at=5,kind=overload          servo 3 raises a hardware error at t = 5 s
    stall:at=2,ms=50                         the emulator's physics stops for 50 ms at t = 2 s
                                             (a starved emulator; real time only)
Times are seconds of control: robot time since the host's first control cycle (its first
Sync Write of setpoints; an approach to the start pose counts too); a window without `to` lasts to
the end. Bus faults wrap an endpoint, as a null modem's manipulator does; device
faults act on the devices when robot time reaches them.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from mobets.firmware_mock.dynamixel import HardwareError
from mobets.firmware_mock.pty_link import Endpoint, Output

from mobets.core.config import ConfigError

BUS_KINDS = ("drop", "corrupt", "delay", "noise")
DEVICE_KINDS = ("silent", "hwerror")
PHYSICS_KINDS = ("stall",)
BUSES = ("dynamixel", "can")
HW_KINDS = {"overload": HardwareError.OVERLOAD, "overheat": HardwareError.OVERHEATING,
            "voltage": HardwareError.INPUT_VOLTAGE}


class FaultSpecError(ConfigError):
    """A --fault value that cannot be used; the message says what form it takes."""


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    bus: str = "dynamixel"
    id: int | None = None
    p: float = 1.0
    ms: float = 0.0
    start: float = 0.0
    stop: float = math.inf
    hw: str = "overload"

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop


def parse_fault(spec: str) -> FaultSpec:
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    kinds = BUS_KINDS + DEVICE_KINDS + PHYSICS_KINDS
    if kind not in kinds:
        raise FaultSpecError(f"--fault {spec!r}: unknown kind '{kind}'; use one of {', '.join(kinds)}")
    args: dict[str, str] = {}
    for item in filter(None, (x.strip() for x in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise FaultSpecError(f"--fault {spec!r}: '{item}' is not key=value")
        args[key.strip()] = value.strip()
    try:
        fault = FaultSpec(
            kind=kind,
            bus=args.pop("bus", "dynamixel"),
            id=int(args.pop("id")) if "id" in args else None,
            p=float(args.pop("p", 1.0)),
            ms=float(args.pop("ms", 0.0)),
            start=float(args.pop("at", args.pop("from", 0.0))),
            stop=float(args.pop("to", math.inf)),
            hw=args.pop("kind", "overload"),
        )
    except ValueError:
        raise FaultSpecError(f"--fault {spec!r}: id, p, ms, at, from and to take numbers") from None
    if args:
        raise FaultSpecError(f"--fault {spec!r}: unknown key(s) {', '.join(sorted(args))}")
    if fault.bus not in BUSES:
        raise FaultSpecError(f"--fault {spec!r}: bus must be one of {', '.join(BUSES)}")
    if not 0.0 <= fault.p <= 1.0:
        raise FaultSpecError(f"--fault {spec!r}: p is a probability in [0, 1]")
    if kind in DEVICE_KINDS and fault.id is None:
        raise FaultSpecError(f"--fault {spec!r}: {kind} needs the servo's id=N")
    if kind == "stall" and fault.ms <= 0:
        raise FaultSpecError(f"--fault {spec!r}: stall needs ms=N, how long the physics stops")
    if kind == "hwerror" and fault.hw not in HW_KINDS:
        raise FaultSpecError(f"--fault {spec!r}: kind must be one of {', '.join(HW_KINDS)}")
    return fault


@dataclass
class FaultyLink:
    """Applies the bus faults of one bus to the replies of its endpoint."""

    inner: Endpoint
    faults: list[FaultSpec]
    clock: object  # a callable giving robot time
    seed: int = 7
    injected: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    def receive(self, data: bytes, now: float) -> Output:
        return self._apply(self.inner.receive(data, now))

    def tick(self, now: float) -> Output:
        return self._apply(self.inner.tick(now))

    def _count(self, kind: str) -> None:
        self.injected[kind] = self.injected.get(kind, 0) + 1

    def _apply(self, output: Output) -> Output:
        t = self.clock()
        active = [f for f in self.faults if f.active(t)]
        if not active:
            return output
        out: Output = []
        for when, data in output:
            keep = True
            for f in active:
                if f.kind == "drop" and self._rng.random() < f.p:
                    keep = False
                    self._count("drop")
                elif f.kind == "delay":
                    when += f.ms / 1000.0
                    self._count("delay")
                elif f.kind == "corrupt" and data and self._rng.random() < f.p:
                    i = self._rng.randrange(len(data))
                    data = data[:i] + bytes([data[i] ^ (1 << self._rng.randrange(8))]) + data[i + 1:]
                    self._count("corrupt")
                elif f.kind == "noise":
                    noisy = bytearray()
                    for b in data:
                        if self._rng.random() < f.p:
                            noisy.append(self._rng.randrange(256))
                            self._count("noise")
                        noisy.append(b)
                    data = bytes(noisy)
            if keep:
                out.append((when, data))
        return out


class DeviceFaults:
    """Unplugs servos and raises their hardware errors when robot time reaches a fault.
    A hardware error's condition goes at `to`, if given (a P2 shutdown stays latched)."""

    def __init__(self, faults: list[FaultSpec], bus, servos):
        self.faults = [f for f in faults if f.kind in DEVICE_KINDS]
        self.bus, self.servos = bus, {s.id: s for s in servos}
        self._raised: set[int] = set()
        self._cleared: set[int] = set()

    def apply(self, t: float) -> None:
        with self.bus.lock:
            for k, f in enumerate(self.faults):
                servo = self.servos.get(f.id)
                if servo is None:
                    continue
                if f.kind == "silent":
                    present = servo in self.bus.devices
                    if f.active(t) and present:
                        self.bus.devices.remove(servo)
                    elif not f.active(t) and not present and t >= f.stop:
                        self.bus.devices.append(servo)
                elif f.kind == "hwerror":
                    if t >= f.start and k not in self._raised:
                        servo.inject_hardware_error(int(HW_KINDS[f.hw]))
                        self._raised.add(k)
                    if t >= f.stop and k in self._raised and k not in self._cleared:
                        servo.clear_hardware_error(int(HW_KINDS[f.hw]))
                        self._cleared.add(k)
