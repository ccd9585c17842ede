"""One full bus cycle over the ptys, against `mobets emulate` in its own process, ours
against the plain libraries'. (`mobets bench` times ours alone, on a robot or emulator.)

    python bench/bus_cycle.py [--cycles N]

"ours" is the control loop's own cycle: RobotHardware.read and .write, as `mobets run`
calls them every period (the arm's Sync Read of Present Current, Velocity and Position,
10 bytes at 126 from the 3 MX-64s, after the wheels' SYNC, their 2 x 2 state frames
taken in between the servos' statuses; then the 2 wheel setpoints and the Sync Write of
Goal Current, 2 bytes at 102). "plain SDK" does the same transactions in the same
order with the SDK's PortHandler and python-can's own slcan. The two buses are two wires,
so the cycle's limit is the slower one's bytes (the arm's, 1.03 ms at 1 Mbps), not their
sum; one row runs them one after the other. Measured per cycle: time (p50, p99), the host
process's CPU time, and the emulator's (its device side: the servos' process and the wheel
boards', each serving its pty; not the physics).

Rows, at 1 and 4 Mbps against the bytes-on-wire limit: the emulated bus times its replies
by wire time at the baud and the servos' return delay (0 here, as configure sets it), so
a cycle can't beat the limit; the ratio says what the rest costs.
The emulator runs in real time in another process, so its physics does not count against
the host's CPU; on a 2-core VM the two still compete for the cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import dynamixel_sdk as sdk
import numpy as np
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.timing import PacketTiming
from mobets.drivers.wheels.can_io import open_can_bus
from mobets.drivers.wheels.client import BusSettings, WheelBoards

from mobets.core.config import load_config
from mobets.hardware import RobotHardware
from mobets.lab.bench import can_cycle_bits, dxl_cycle_bytes, time_cycles
from mobets.loop.cpu import cpu_seconds
from mobets.loop.realtime import enter_realtime, leave_realtime

IDS = (1, 2, 3)
# The bytes and bits of one cycle, as `mobets bench` counts them (mobets/lab/bench.py).
DXL_READ_BYTES, DXL_BYTES = dxl_cycle_bytes(2, len(IDS))
CAN_BITS = can_cycle_bits()


def start_emulator(baud: int) -> tuple[subprocess.Popen, dict]:
    exe = Path(sys.executable).parent / "mobets"
    proc = subprocess.Popen([str(exe), "emulate", "--print-ports", "--set", f"dynamixel.baud={baud}"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    ports = json.loads(proc.stdout.readline())
    return proc, ports


def run(kind: str, baud: int, cycles: int, parallel: bool = True) -> dict:
    proc, ports = start_emulator(baud)
    try:
        cfg = load_config(overrides=(f"dynamixel.baud={baud}",))
        emulator = Cpu(proc.pid, ports.get("wheels_pid"))
        emulator.notes = []
        if kind == "ours" and parallel:
            times, arm_times, failures, (cpu, wall, emulator_cpu) = _hardware_cycles(cfg, ports, cycles, emulator)
        else:
            times, arm_times, failures, (cpu, wall, emulator_cpu) = _library_cycles(kind, cfg, ports, cycles,
                                                                                    parallel, emulator)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    arm_s, can_s = DXL_BYTES * 10 / baud, CAN_BITS / 1_000_000
    limit = max(arm_s, can_s) if parallel else arm_s + can_s
    return {
        "kind": kind if parallel else f"{kind}, one bus after the other", "baud": baud, "p50_ms": float(np.percentile(times, 50) * 1e3),
        "p99_ms": float(np.percentile(times, 99) * 1e3), "read_p50_ms": float(np.percentile(arm_times, 50) * 1e3),
        "read_limit_ms": DXL_READ_BYTES * 10 / baud * 1e3, "cpu_ms_per_cycle": cpu / cycles * 1e3,
        "cpu_over_wall": cpu / wall, "failures": failures, "limit_ms": limit * 1e3,
        "emulator_cpu_ms_per_cycle": emulator_cpu / cycles * 1e3, "notes": emulator.notes,
    }


class Cpu:
    """CPU seconds of this process and of the emulator's device side (the servos' process
    and the wheel boards'), and wall time, over the cycles alone."""

    def __init__(self, *emulator_pids: int | None):
        self.pids = [p for p in emulator_pids if p is not None]

    def _emulator_s(self) -> float:
        seconds = [cpu_seconds(p) for p in self.pids]
        return math.nan if any(s is None for s in seconds) else sum(seconds)

    def start(self) -> None:
        """The cycles start: with the loop's own treatment (SCHED_FIFO above the emulator's
        servers, the garbage collector off), as `mobets run` gives its loop."""
        self.notes = enter_realtime()
        self._at = (time.process_time(), time.perf_counter(), self._emulator_s())

    def stop(self) -> tuple[float, float, float]:
        leave_realtime()
        cpu, wall, emulator = self._at
        return time.process_time() - cpu, time.perf_counter() - wall, self._emulator_s() - emulator


def _hardware_cycles(cfg, ports: dict, cycles: int, cpu: Cpu) -> tuple:
    """The loop's own cycle: RobotHardware.read then .write, each cycle's time, its read's
    (the arm's Sync Read with the wheels' frames taken in between), the failed cycles, and
    the CPU over the cycles."""
    hw = RobotHardware(cfg, ports["dynamixel"], "slcan", ports["can"], rate_hz=cfg.loop.rate_hz)
    try:
        hw.configure()
        hw.activate()
        cpu.start()
        times, arm_times, failures = time_cycles(hw, cycles)
        spent = cpu.stop()
    finally:
        hw.deactivate()
        hw.close()
    return times, arm_times, failures, spent


def _library_cycles(kind: str, cfg, ports: dict, cycles: int, parallel: bool, cpu: Cpu) -> tuple:
    """The same transactions on the libraries' own classes: "plain SDK" is dynamixel-sdk's
    PortHandler and python-can's slcan; "ours" here is our TransportPortHandler and
    FastSlcanBus, for the row that runs the two buses one after the other."""
    baud = cfg.dynamixel.baud
    if kind == "ours":
        port = TransportPortHandler.from_url(ports["dynamixel"], baud, 2.0, PacketTiming(return_delay_s=0.0))
    else:
        port = sdk.PortHandler(ports["dynamixel"])
    port.openPort()
    port.setBaudRate(baud)
    ph = sdk.PacketHandler(2.0)
    for i in IDS:  # what configure does: RDT 0, current mode
        ph.write1ByteTxRx(port, i, 9, 0)
        ph.write1ByteTxRx(port, i, 11, 0)
    bus = (open_can_bus("slcan", ports["can"], 1_000_000) if kind == "ours"
           else can.Bus(interface="slcan", channel=ports["can"], bitrate=1_000_000))
    try:
        # python-can's slcan writes through pyserial, which can report a timeout for a frame
        # that went out (drivers/transport/fd_write.py): a generous one keeps it running.
        wheels = WheelBoards(bus, cfg.actuators.wheel, BusSettings(send_timeout_s=0.5))
        wheels.configure(timeout=2.0)
        reader = sdk.GroupSyncRead(port, ph, 126, 10)
        writer = sdk.GroupSyncWrite(port, ph, 102, 2)
        for i in IDS:
            reader.addParam(i)
            writer.addParam(i, [0, 0])
        cpu.start()
        times, read_times, failures = _cycles(reader, writer, wheels, cycles, parallel)
        return times, read_times, failures, cpu.stop()
    finally:
        bus.shutdown()
        port.closePort()


def _cycles(reader, writer, wheels: WheelBoards, cycles: int, parallel: bool) -> tuple[np.ndarray, np.ndarray, int]:
    """Each cycle's time, its read part's, and the failed cycles, in the loop's order."""
    times, arm_times = np.empty(cycles), np.empty(cycles)
    failures = 0
    for k in range(cycles):
        t0 = time.perf_counter()
        if parallel:
            wheels.sync()  # the boards answer on their wire while the servos answer on theirs
        ok = reader.txRxPacket() == sdk.COMM_SUCCESS
        for i in IDS:
            reader.getData(i, 132, 4)
        if not parallel:
            wheels.sync()
        reading = wheels.read(0.05)
        arm_times[k] = time.perf_counter() - t0
        wheels.write_torque(0.0, 0.0)
        writer.txPacket()
        times[k] = time.perf_counter() - t0
        failures += (not ok) or bool(reading.missing)
    return times, arm_times, failures


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=2000)
    args = ap.parse_args()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    rows = [run("ours", 1_000_000, args.cycles), run("plain SDK", 1_000_000, args.cycles),
            run("ours", 1_000_000, args.cycles, parallel=False),
            run("ours", 4_000_000, args.cycles), run("plain SDK", 4_000_000, args.cycles)]
    print(f"| PortHandler | baud | cycle p50 ms | p99 ms | wire limit ms | p50 / limit | read p50 ms | "
          f"Sync Read wire ms | host CPU ms/cycle | CPU / wall | emulator CPU ms/cycle | failed cycles |  "
          f"({args.cycles} cycles each)")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['kind']} | {r['baud'] / 1e6:g} M | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | {r['limit_ms']:.2f} | "
              f"{r['p50_ms'] / r['limit_ms']:.2f} | {r['read_p50_ms']:.2f} | {r['read_limit_ms']:.2f} | "
              f"{r['cpu_ms_per_cycle']:.2f} | {r['cpu_over_wall']:.2f} | {r['emulator_cpu_ms_per_cycle']:.2f} | "
              f"{r['failures']} |")
    for note in sorted({n for r in rows for n in r["notes"]}):
        print(f"note: {note}")
    ours, plain = rows[0], rows[1]
    print(f"\nAt 1 Mbps, ours / plain SDK: time {ours['p50_ms'] / plain['p50_ms']:.2f}, "
          f"CPU {ours['cpu_ms_per_cycle'] / plain['cpu_ms_per_cycle']:.2f}")


if __name__ == "__main__":
    main()
