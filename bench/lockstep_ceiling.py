"""Where a lock-step cycle's time goes, and the rate each side alone would allow.

    python bench/lockstep_ceiling.py [--cycles N] [--rate HZ] [--runs K] [--profile]

Issue 14 asks for lock-step at 2500 cycles per second at 500 Hz (0.4 ms a cycle) through
the real ptys and the real SDK. A lock-step cycle is one process after the other: the host
writes the setpoints, the emulator steps its plant and answers the reads, the host works
out the next torques. So the cycle is at least the host's CPU plus the emulator's, and
each one alone bounds the rate even if the other cost nothing.

Two measurements, each its own processes:
- the bus cycle alone: RobotHardware.read then .write (zero torques), as the loop calls
  them, against `mobets emulate --lockstep` in its own process: wall time per cycle, this
  process's CPU per cycle (dynamixel-sdk, python-can, our drivers) and the emulator's
  (its servos, boards and plant, in one process in lock-step);
- the whole run: `mobets run --emulate --lockstep` (the loop with its law, pose feedback
  and telemetry): cycles per second, and its loop's CPU per cycle from metrics.json.
Each printed beside the target's 0.4 ms. `--profile` prints cProfile's top functions of the
host's side of one run's bus cycles (its per-call overhead inflates the small functions:
read it for where the calls go, and the table for the time).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from startup import CYCLES_TARGET, MOBETS, wall_s  # bench/, beside this script

from mobets.core.config import load_config
from mobets.hardware import RobotHardware
from mobets.lab.bench import time_cycles
from mobets.loop.cpu import cpu_seconds


def bus_cycle(rate_hz: float, cycles: int, profile: cProfile.Profile | None = None) -> dict[str, float]:
    """Per cycle, in ms: the wall time (median), the host's CPU and the emulator's."""
    proc = subprocess.Popen([MOBETS, "emulate", "--lockstep", "--rate", repr(rate_hz), "--print-ports"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        ports = json.loads(proc.stdout.readline())
        cfg = load_config()
        hw = RobotHardware(cfg, ports["dynamixel"], "slcan", ports["can"], rate_hz=rate_hz)
        try:
            hw.configure()
            hw.activate()
            time_cycles(hw, 200)  # warm: the first cycles compile and fill caches
            host0, emu0, wall0 = time.process_time(), cpu_seconds(proc.pid), time.perf_counter()
            if profile is not None:
                profile.enable()
            times, _, failed = time_cycles(hw, cycles)
            if profile is not None:
                profile.disable()
            host, emu, wall = time.process_time() - host0, cpu_seconds(proc.pid) - emu0, time.perf_counter() - wall0
        finally:
            hw.deactivate()
            hw.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    ms = 1e3 / cycles
    return {"wall_p50": float(np.median(times)) * 1e3, "wall_mean": wall * ms, "host_cpu": host * ms,
            "emulator_cpu": emu * ms, "failed": failed}


def whole_run(rate_hz: float, seconds: float) -> dict[str, float]:
    """`mobets run --emulate --lockstep`: cycles per second, and its loop's CPU per cycle (ms)."""
    with tempfile.TemporaryDirectory() as out:
        wall_s(["run", "--emulate", "--lockstep", "--rate", repr(rate_hz), "--duration", repr(seconds),
                "--viewer", "none", "--no-figures"], Path(out))
        loop = json.loads((Path(out) / "metrics.json").read_text())["loop"]
    rate = float(loop["achieved_rate_hz"])
    return {"cycles_s": rate, "loop_cpu": float(loop["cpu_percent"]) / 100.0 / rate * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--profile", action="store_true", help="cProfile the host's bus cycles of the first run")
    a = ap.parse_args()
    profile = cProfile.Profile() if a.profile else None
    target_ms = 1e3 / CYCLES_TARGET
    print(f"target: {CYCLES_TARGET:.0f} cycles per second, {target_ms:.2f} ms a cycle\n")
    print("| run | bus cycle wall p50 ms | host CPU ms | emulator CPU ms | host + emulator ms | "
          "`mobets run` cycles/s | its loop CPU ms | rate if the emulator cost nothing | "
          "if the host's bus cycle cost nothing |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k in range(a.runs):
        b, r = bus_cycle(a.rate, a.cycles, profile if k == 0 else None), whole_run(a.rate, a.cycles / a.rate)
        print(f"| {k + 1} | {b['wall_p50']:.2f} | {b['host_cpu']:.2f} | {b['emulator_cpu']:.2f} | "
              f"{b['host_cpu'] + b['emulator_cpu']:.2f} | {r['cycles_s']:.0f} | {r['loop_cpu']:.2f} | "
              f"{1e3 / r['loop_cpu']:.0f} | {1e3 / b['emulator_cpu']:.0f} |"
              + (f" ({b['failed']} failed cycles)" if b["failed"] else ""))
    if profile is not None:
        text = io.StringIO()
        pstats.Stats(profile, stream=text).sort_stats("tottime").print_stats(30)
        print(f"\nthe host's side of {a.cycles} bus cycles, by own time:\n{text.getvalue()}")


if __name__ == "__main__":
    main()
