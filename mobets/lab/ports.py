"""`mobets ports`: the serial ports and CAN interfaces this machine has, and the running
emulators, with what a Dynamixel or CAN user needs to know of each.

Serial ports come from pyserial's `list_ports` (USB description, serial number, VID:PID);
an FTDI adapter also shows its latency timer, with the exact fix when it is above 1 ms
(a reply waits that long: 16 ms caps the bus near 55 Hz). SocketCAN interfaces are read
from sysfs (type 280, ARPHRD_CAN): python-can's own lookup shells out to `ip` and logs a
traceback where it is missing. USB CDC-ACM ports are the usual SLCAN adapters (CANable,
CANtact), so they are named as candidates for `--can slcan:PORT`.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable

from serial.tools import list_ports

from mobets.drivers.transport import ftdi_latency_warning, read_latency_timer
from mobets.emulator_registry import RunningEmulator, running_emulators

ARPHRD_CAN = 280
FTDI_VID = 0x0403


@dataclass(frozen=True)
class SerialPortInfo:
    device: str
    description: str
    serial_number: str | None
    usb_id: str | None  # "0403:6014"
    manufacturer: str | None
    latency_timer_ms: int | None  # FTDI adapters only
    fix: str | None  # the latency timer's, when it is above 1 ms

    @property
    def slcan_candidate(self) -> bool:
        return os.path.basename(self.device).startswith("ttyACM")


@dataclass(frozen=True)
class CanInterface:
    name: str
    up: bool

    @property
    def can_spec(self) -> str:
        return f"socketcan:{self.name}"


@dataclass(frozen=True)
class Ports:
    serial: tuple[SerialPortInfo, ...]
    can: tuple[CanInterface, ...]
    emulators: tuple[RunningEmulator, ...]

    def as_dict(self) -> dict:
        return {"serial": [asdict(p) | {"slcan_candidate": p.slcan_candidate} for p in self.serial],
                "can": [asdict(c) | {"can_spec": c.can_spec} for c in self.can],
                "emulators": [asdict(e) | {"can_spec": e.can_spec} for e in self.emulators]}


def serial_ports(sysfs_root: str = "/sys", comports: Callable[[], Iterable] = list_ports.comports) -> list[SerialPortInfo]:
    found = []
    for p in sorted(comports(), key=lambda p: p.device):
        usb_id = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None and p.pid is not None else None
        ftdi = p.vid == FTDI_VID or os.path.basename(p.device).startswith("ttyUSB")
        found.append(SerialPortInfo(
            device=p.device, description=p.description if p.description != "n/a" else "",
            serial_number=p.serial_number, usb_id=usb_id, manufacturer=p.manufacturer,
            latency_timer_ms=read_latency_timer(p.device, sysfs_root) if ftdi else None,
            fix=ftdi_latency_warning(p.device, sysfs_root) if ftdi else None))
    return found


def can_interfaces(sysfs_root: str = "/sys") -> list[CanInterface]:
    net = Path(sysfs_root) / "class" / "net"
    found = []
    for iface in sorted(net.iterdir()) if net.is_dir() else []:
        try:
            if int((iface / "type").read_text().strip()) != ARPHRD_CAN:
                continue
            state = (iface / "operstate").read_text().strip() if (iface / "operstate").exists() else "unknown"
        except (OSError, ValueError):
            continue
        found.append(CanInterface(iface.name, up=state in ("up", "unknown")))
    return found


def find_ports(sysfs_root: str = "/sys", comports: Callable[[], Iterable] = list_ports.comports,
               registry: Path | None = None) -> Ports:
    return Ports(tuple(serial_ports(sysfs_root, comports)), tuple(can_interfaces(sysfs_root)),
                 tuple(running_emulators(registry)))


def describe(ports: Ports) -> list[str]:
    """The table a person reads."""
    lines = ["Serial ports:"]
    for p in ports.serial:
        facts = [x for x in (p.description, p.manufacturer, p.usb_id and f"USB {p.usb_id}",
                             p.serial_number and f"serial {p.serial_number}") if x]
        if p.latency_timer_ms is not None:
            facts.append(f"latency timer {p.latency_timer_ms} ms" + (" OK" if p.latency_timer_ms == 1 else " WARN"))
        if p.slcan_candidate:
            facts.append(f"an SLCAN adapter? --can slcan:{p.device}")
        lines.append(f"  {p.device}  " + (", ".join(facts) or "no USB device (a built-in UART)"))
        if p.fix:
            lines.append(f"    fix: {p.fix.split(': ', 1)[1]}")
    if not ports.serial:
        lines.append("  none (is the adapter plugged in? `dmesg | tail` shows what the kernel saw)")
    lines.append("CAN interfaces (SocketCAN):")
    lines += [f"  {c.name}  {'up' if c.up else 'down: sudo ip link set ' + c.name + ' up type can bitrate 1000000'}"
              f"  --can {c.can_spec}" for c in ports.can] or ["  none"]
    if ports.emulators:
        lines.append("Emulators (mobets emulate):")
        lines += [f"  pid {e.pid}: Protocol {e.protocol}.0 over {e.link}{', lock-step' if e.lockstep else ''}: "
                  f"--port {e.dynamixel} --can {e.can_spec}" for e in ports.emulators]
    return lines
