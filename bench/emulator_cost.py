"""The emulator's device side per lock-step cycle, without the ptys: the host's own bytes replayed.

    python bench/emulator_cost.py [--cycles N] [--rate HZ] [--runs K] [--profile]

A lock-step cycle is the host's CPU then the emulator's, one after the other
(bench/lockstep_ceiling.py). This isolates the emulator's Python from its ptys and
threads: RobotHardware drives a lock-step Emulator in this process over real ptys while
each bus's devices note every packet as it runs (in the order lock-step ran them, a
packet held for the other bus after the one that released it); then a fresh Emulator's
endpoints are handed the same packets in that order on one thread, with no pty, and the
replay of the cycles is timed. `--profile` prints cProfile's top functions of one
replay. Against the emulator process's CPU per cycle (lockstep_ceiling.py), the
difference is the serving: ptys, select, threads.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import threading
import time

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.firmware_mock.emulator import Emulator, EmulatorOptions
from mobets.hardware import RobotHardware
from mobets.lab.bench import time_cycles


class PacketRecorder:
    """Stands in for a bus's devices behind lock-step (Coupled.inner) and notes each
    packet's bytes as it runs: the order lock-step ran them in, holds already resolved."""

    def __init__(self, inner, bus: str, log: list, lock: threading.Lock):
        self.inner, self.bus, self.log, self.lock = inner, bus, log, lock

    def receive_packet(self, data: bytes, now: float):
        used, out = self.inner.receive_packet(data, now)
        with self.lock:
            self.log.append((self.bus, bytes(data[:used])))
        return used, out

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


def _emulator(rate_hz: float) -> Emulator:
    cfg = load_config()
    return Emulator(cfg, load_scenario(scenario_path(cfg)), EmulatorOptions(lockstep=True, rate_hz=rate_hz))


def record(rate_hz: float, cycles: int) -> tuple[list, int]:
    """The packets the host sent each bus over set-up and `cycles` cycles, and where the cycles start."""
    emulator, log, lock = _emulator(rate_hz), [], threading.Lock()
    for name, link in emulator.links.items():  # Coupled endpoints: no faults, no radio
        link.endpoint.inner = PacketRecorder(link.endpoint.inner, name, log, lock)
    emulator.start()
    hw = RobotHardware(load_config(), emulator.ports["dynamixel"], "slcan", emulator.ports["can"], rate_hz=rate_hz)
    try:
        hw.configure()
        hw.activate()
        time_cycles(hw, 50)
        start = len(log)
        time_cycles(hw, cycles)
    finally:
        hw.deactivate()
        hw.close()
        emulator.stop()
    return log, start


def replay(log: list, start: int, rate_hz: float, profile: cProfile.Profile | None = None) -> tuple[float, int]:
    """Seconds of the cycles' replay and the cycles it stepped."""
    emulator = _emulator(rate_hz)
    endpoints = {name: link.endpoint for name, link in emulator.links.items()}
    emulator.robot.clock.boards_input_pending = None  # one thread: the boards' bytes are in before the read
    for bus, data in log[:start]:
        endpoints[bus].receive(data, time.monotonic())
    cycles0, t0 = emulator.robot.clock.cycles, time.perf_counter()
    if profile is not None:
        profile.enable()
    for bus, data in log[start:]:
        endpoints[bus].receive(data, time.monotonic())
    if profile is not None:
        profile.disable()
    took = time.perf_counter() - t0
    for link in emulator.links.values():
        link.stop()
    return took, emulator.robot.clock.cycles - cycles0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args()
    log, start = record(a.rate, a.cycles)
    print(f"recorded {len(log) - start} packets over {a.cycles} cycles ({start} in set-up)")
    replay(log, start, a.rate)  # warm: numba's dispatch, the caches
    for k in range(a.runs):
        took, cycles = replay(log, start, a.rate)
        print(f"replay {k + 1}: {cycles} cycles, {took * 1e6 / max(cycles, 1):.0f} us per cycle")
    if a.profile:
        profile = cProfile.Profile()
        replay(log, start, a.rate, profile)
        pstats.Stats(profile).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
