"""The in-process emulator session and helpers the emulator's end-to-end tests share.

An Emulator started in this process, the unmodified SDK PortHandler (and python-can's
slcan) opened on its ptys, the register addresses the tests use, and waits that poll the
robot's state rather than sleep a fixed time.
"""

from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import can
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from mobets.drivers.wheels import BusSettings
from mobets.firmware_mock.emulator import Emulator, EmulatorOptions
from sdk_patience import TRIES, Patient, drain

ROOT = Path(__file__).resolve().parents[1]
MOBETS = Path(sys.executable).parent / "mobets"
BAUD = 1_000_000
IDS = (1, 2, 3)
COUNT_RAD = 2 * math.pi / 4096
ZERO = 2048
OK = (COMM_SUCCESS, 0)

# Present Current(126) 2 + Present Velocity(128) 4 + Present Position(132) 4
STATE_ADDR, STATE_LEN = 126, 10
GOAL_CURRENT, TORQUE_ENABLE, OPERATING_MODE, HW_ERROR = 102, 64, 11, 70
# A generous watchdog: a loaded test machine must not trip the boards between two cycles.
# A generous send timeout: pyserial raises "Write timeout" when a write merely *took* longer
# than it, and here the emulator's physics shares the GIL with the host.
SETTINGS = BusSettings(watchdog_s=0.5, send_timeout_s=0.5)
JOINT_NAMES = ("R", "L", "1", "2", "3")


def s16(v: int) -> int:
    return v - 0x10000 if v & 0x8000 else v


def s32(v: int) -> int:
    return v - (1 << 32) if v & 0x8000_0000 else v


def counts(angle: float) -> int:
    return ZERO + round(angle / COUNT_RAD)


def u16(v: int) -> list[int]:
    return list((v & 0xFFFF).to_bytes(2, "little"))


def sync_read(sr, port) -> int:
    for attempt in range(TRIES):
        result = sr.txRxPacket()
        if result != COMM_RX_TIMEOUT or attempt == TRIES - 1:
            return result
        drain(port)


@contextmanager
def session(cfg, scenario, *, can_bus: bool = False, protocol: int = 2, **options):
    """An in-process emulator with the SDK (and optionally slcan) opened on its ptys."""
    em = Emulator(cfg, scenario, EmulatorOptions(protocol=protocol, **options)).start()
    with ExitStack() as stack:
        stack.callback(em.stop)
        port = PortHandler(em.ports["dynamixel"])
        assert port.openPort() and port.setBaudRate(BAUD)
        stack.callback(port.closePort)
        bus = None
        if can_bus:
            bus = can.Bus(interface="slcan", channel=em.ports["can"], bitrate=1_000_000, sleep_after_open=0)
            stack.callback(bus.shutdown)
        yield em, port, Patient(PacketHandler(float(protocol))), bus
    for name, link in em.links.items():
        assert link.error is None, f"{name} link failed: {link.error!r}"


def wait_for(predicate, timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


def wait_robot_time(em, t: float, timeout: float = 3.0) -> None:
    assert wait_for(lambda: em.robot.t >= t, timeout), f"robot time stuck at {em.robot.t}"


def read_positions(port, ph) -> list[int]:
    out = []
    for i in IDS:
        value, result, error = ph.read4ByteTxRx(port, i, 132)
        assert (result, error) == OK
        out.append(s32(value))
    return out


def current_mode_torque_on(port, ph, goals: dict[int, int]) -> None:
    """Operating Mode 0 (EEPROM, before Torque Enable), the Goal Currents, then torque on."""
    for i in IDS:
        assert ph.write1ByteTxRx(port, i, OPERATING_MODE, 0) == OK
        if i in goals:  # in lock-step a Goal Current write is a setpoint of the cycle
            assert ph.write2ByteTxRx(port, i, GOAL_CURRENT, goals[i] & 0xFFFF) == OK
        assert ph.write1ByteTxRx(port, i, TORQUE_ENABLE, 1) == OK


def zero_goals(port, ph) -> int:
    """A Sync Write of Goal Current 0 to every servo: a control cycle's setpoints."""
    sw = GroupSyncWrite(port, ph.raw, GOAL_CURRENT, 2)
    for i in IDS:
        assert sw.addParam(i, u16(0))
    return sw.txPacket()


def spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([str(MOBETS), "emulate", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def read_ports_line(proc: subprocess.Popen, timeout: float = 20.0) -> dict[str, str]:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    assert ready, "mobets emulate printed no ports line"
    line = proc.stdout.readline()
    if not line:
        proc.wait(timeout=10)
        raise AssertionError(f"mobets emulate exited {proc.returncode}: {proc.stderr.read()}")
    ports = json.loads(line)
    # in real time also where a host finds the physics' clock (firmware_mock/clock.py)
    assert set(ports) - {"clock", "physics_pid", "wheels_pid"} == {"dynamixel", "can"}
    for path in (ports["dynamixel"], ports["can"]):
        assert path.startswith("/dev/pts/") and os.path.exists(path)
    return ports


def stop_process(proc: subprocess.Popen, sig: int, group: bool = False) -> tuple[str, str]:
    """Signal the emulator, or (group: as a terminal's Ctrl-C does) its whole process group."""
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    try:
        rest, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError(f"mobets emulate ignored signal {sig}")
    return rest, err
