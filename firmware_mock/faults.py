"""Fault injection, per bus or device and per time window.

A fault is given as `KIND:key=value,...`, for example
    drop:bus=dynamixel,p=0.5,from=2,to=3     replies lost with probability p
    corrupt:bus=can,p=0.01                   one byte of a reply flipped
    delay:bus=dynamixel,ms=5                 replies late by 5 ms
    noise:bus=dynamixel,p=0.001              random bytes injected into replies, per byte
    silent:id=2,from=4                       servo 2 stops answering (unplugged) 4 s into the run
    silent:board=left,from=1                 the left wheel board goes off the CAN bus at t = 1 s
    hwerror:id=3,at=5,kind=overload          servo 3 raises a hardware error at t = 5 s
                                             (overload, overheat or voltage)
    hwerror:board=right,at=2,kind=overcurrent
                                             the right wheel board latches a fault at t = 2 s
                                             (overcurrent, encoder, undervoltage or overtemperature)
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
from dataclasses import dataclass, field, replace

from mobets.drivers.wheels.frames import Fault as BoardFault
from mobets.firmware_mock.dynamixel import HardwareError
from mobets.firmware_mock.fault_grammar import BOARD_ERRORS, BUS_KINDS, BUSES, DEVICE_KINDS, PHYSICS_KINDS, SERVO_ERRORS, SIDES
from mobets.firmware_mock.pty_link import Endpoint, Output

from mobets.core.config import ConfigError

HW_KINDS = {"overload": HardwareError.OVERLOAD, "overheat": HardwareError.OVERHEATING,
            "voltage": HardwareError.INPUT_VOLTAGE}
BOARD_KINDS = {"overcurrent": BoardFault.OVERCURRENT, "encoder": BoardFault.ENCODER,
               "undervoltage": BoardFault.UNDERVOLTAGE, "overtemperature": BoardFault.OVERTEMPERATURE}
assert tuple(HW_KINDS) == SERVO_ERRORS and tuple(BOARD_KINDS) == BOARD_ERRORS  # the grammar names these


class FaultSpecError(ConfigError):
    """A --fault value that cannot be used; the message says what form it takes."""


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    bus: str = "dynamixel"
    id: int | None = None
    board: str | None = None  # a wheel board's side, for the device kinds
    p: float = 1.0
    ms: float = 0.0
    start: float = 0.0
    stop: float = math.inf
    hw: str | None = None  # the hardware error's kind (hwerror)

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
            board=args.pop("board", None),
            p=float(args.pop("p", 1.0)),
            ms=float(args.pop("ms", 0.0)),
            start=float(args.pop("at", args.pop("from", 0.0))),
            stop=float(args.pop("to", math.inf)),
            hw=args.pop("kind", None),
        )
    except ValueError:
        raise FaultSpecError(f"--fault {spec!r}: id, p, ms, at, from and to take numbers") from None
    if args:
        raise FaultSpecError(f"--fault {spec!r}: unknown key(s) {', '.join(sorted(args))}")
    if fault.bus not in BUSES:
        raise FaultSpecError(f"--fault {spec!r}: bus must be one of {', '.join(BUSES)}")
    if not 0.0 <= fault.p <= 1.0:
        raise FaultSpecError(f"--fault {spec!r}: p is a probability in [0, 1]")
    if kind == "stall" and fault.ms <= 0:
        raise FaultSpecError(f"--fault {spec!r}: stall needs ms=N, how long the physics stops")
    return _check_device(spec, fault) if kind in DEVICE_KINDS else fault


def _check_device(spec: str, fault: FaultSpec) -> FaultSpec:
    """A device fault names one servo (id=N) or one wheel board (board=right|left), and a
    hardware error one of that device's kinds (the servo's default: overload)."""
    if fault.id is not None and fault.board is not None:
        raise FaultSpecError(f"--fault {spec!r}: {fault.kind} names one device: id=N or board=..., not both")
    if fault.id is None and fault.board is None:
        raise FaultSpecError(f"--fault {spec!r}: {fault.kind} needs a servo's id=N or a wheel board=right|left")
    if fault.board is not None and fault.board not in SIDES:
        raise FaultSpecError(f"--fault {spec!r}: board must be one of {', '.join(SIDES)}")
    if fault.kind != "hwerror":
        return fault
    kinds = HW_KINDS if fault.id is not None else BOARD_KINDS
    if fault.hw is None and fault.id is not None:
        return replace(fault, hw="overload")
    if fault.hw not in kinds:
        raise FaultSpecError(f"--fault {spec!r}: kind must be one of {', '.join(kinds)}")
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
        # Replies and unsolicited frames (heartbeats, on the wall clock) draw from streams
        # of their own: which replies a lock-step run loses depends on the replies alone.
        self._replies_rng = random.Random(self.seed)
        self._ticks_rng = random.Random(self.seed + 1)

    def receive(self, data: bytes, now: float) -> Output:
        return self._apply(self.inner.receive(data, now), self._replies_rng)

    def tick(self, now: float) -> Output:
        return self._apply(self.inner.tick(now), self._ticks_rng)

    def _count(self, kind: str) -> None:
        self.injected[kind] = self.injected.get(kind, 0) + 1

    def _apply(self, output: Output, rng: random.Random) -> Output:
        t = self.clock()
        active = [f for f in self.faults if f.active(t)]
        if not active:
            return output
        out: Output = []
        for when, data in output:
            keep = True
            for f in active:
                if f.kind == "drop" and rng.random() < f.p:
                    keep = False
                    self._count("drop")
                elif f.kind == "delay":
                    when += f.ms / 1000.0
                    self._count("delay")
                elif f.kind == "corrupt" and data and rng.random() < f.p:
                    i = rng.randrange(len(data))
                    data = data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1:]
                    self._count("corrupt")
                elif f.kind == "noise":
                    noisy = bytearray()
                    for b in data:
                        if rng.random() < f.p:
                            noisy.append(rng.randrange(256))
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
        self.faults = [f for f in faults if f.kind in DEVICE_KINDS and f.id is not None]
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


class BoardFaults:
    """Takes wheel boards off the bus and latches their faults when robot time reaches a
    fault. It wraps the boards' endpoint and looks at each packet and tick, so it acts
    where the boards live: the emulator's process in lock-step, the boards' own process in
    real time."""

    def __init__(self, inner: Endpoint, faults: list[FaultSpec], boards, clock):
        self.inner, self.clock = inner, clock
        self.faults = [f for f in faults if f.kind in DEVICE_KINDS and f.board is not None]
        self.boards = dict(zip(SIDES, boards))
        self._raised: set[int] = set()

    def receive(self, data: bytes, now: float) -> Output:
        self.apply(self.clock(), now)
        return self.inner.receive(data, now)

    def tick(self, now: float) -> Output:
        self.apply(self.clock(), now)
        return self.inner.tick(now)

    def apply(self, t: float, now: float) -> None:
        for k, f in enumerate(self.faults):
            board = self.boards[f.board]
            if f.kind == "silent":
                board.connected = not f.active(t)
            elif t >= f.start and k not in self._raised:
                board.inject_fault(BOARD_KINDS[f.hw], now)
                self._raised.add(k)


def on_the_boards_side(fault: FaultSpec) -> bool:
    """A fault the boards' side applies: the CAN bus's, or a board's own."""
    return fault.kind in BUS_KINDS and fault.bus == "can" or fault.board is not None


def attach_faults(robot, faults: list[FaultSpec], buses=("dynamixel", "can")) -> dict[str, Endpoint]:
    """The robot's endpoints for `buses`, each with its faults, windows counted on robot
    time from the first control cycle; the servos' own faults hooked on the physics' steps
    (those due at t = 0 hold at once, before the first step)."""
    servo_faults = DeviceFaults(faults, robot.dynamixel, robot.servos)
    if servo_faults.faults and "dynamixel" in buses:
        robot.on_step.append(lambda t: servo_faults.apply(robot.fault_time()))
        servo_faults.apply(0.0)
    made = {"dynamixel": robot.dynamixel_endpoint, "can": robot.can_endpoint}
    endpoints: dict[str, Endpoint] = {}
    for name in buses:
        endpoint = made[name]()
        if name == "can":
            board_faults = BoardFaults(endpoint, faults, robot.boards, robot.fault_time)
            endpoint = board_faults if board_faults.faults else endpoint
        bus_faults = [f for f in faults if f.kind in BUS_KINDS and f.bus == name]
        endpoints[name] = FaultyLink(endpoint, bus_faults, robot.fault_time) if bus_faults else endpoint
    return endpoints
