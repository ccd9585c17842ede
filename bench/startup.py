"""What a campaign of short runs pays per run: the commands' start-up, and lock-step's pace.

    python bench/startup.py [--runs N] [--rate HZ] [--seconds S]

Times, from outside, the whole of `mobets simulate --duration 0.1` and of `mobets run
--emulate --lockstep --duration 0.1` (imports, the compiled code's load, the emulator's and
the loop's processes, the files, the processes' ends), N runs each, taken in turn so that
the machine's drift falls on both; then one lock-step run of S seconds at HZ, whose
`loop.achieved_rate_hz` is its cycles per second. Prints min / median / max beside issue
14's targets (1.5 s, 3 s, 2500 cycles per second at 500 Hz). This machine's speed moves
2-3x between hours: compare figures from one call only.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MOBETS = str(Path(sys.executable).parent / "mobets")
# Start-up to the run's files: the figures drawn after them (a few seconds) are not start-up.
COMMANDS = {  # name -> (arguments after `mobets`, the target in s)
    "simulate --duration 0.1": (["simulate", "--duration", "0.1", "--viewer", "none", "--no-figures"], 1.5),
    "run --emulate --lockstep --duration 0.1": (["run", "--emulate", "--lockstep", "--duration", "0.1",
                                                 "--viewer", "none", "--no-figures"], 3.0),
}
CYCLES_TARGET = 2500.0


def wall_s(args: list[str], out: Path) -> float:
    start = time.monotonic()
    done = subprocess.run([MOBETS, *args, "--out", str(out)], capture_output=True, text=True)
    took = time.monotonic() - start
    if done.returncode != 0:
        raise SystemExit(f"mobets {' '.join(args)} failed ({done.returncode}): {done.stderr.strip()[-300:]}")
    return took


def cycles_per_s(rate_hz: float, seconds: float, out: Path) -> float:
    wall_s(["run", "--emulate", "--lockstep", "--rate", repr(rate_hz), "--duration", repr(seconds),
            "--viewer", "none", "--no-figures"], out)
    return float(json.loads((out / "metrics.json").read_text())["loop"]["achieved_rate_hz"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    with tempfile.TemporaryDirectory() as tmp:
        wall_s(COMMANDS["simulate --duration 0.1"][0], Path(tmp) / "warm")  # numba's cache, the reference's
        for k in range(a.runs):
            for name, (args, _) in COMMANDS.items():
                times[name].append(wall_s(args, Path(tmp) / f"{k}"))
        rate = cycles_per_s(a.rate, a.seconds, Path(tmp) / "pace")
    for name, (_, target) in COMMANDS.items():
        t = times[name]
        print(f"mobets {name:42s} min/median/max {min(t):.2f}/{statistics.median(t):.2f}/{max(t):.2f} s "
              f"(target {target:g} s; {a.runs} runs)")
    print(f"lock-step at {a.rate:g} Hz, {a.seconds:g} s: {rate:.0f} cycles per second "
          f"({rate / a.rate:.2f}x real time; target {CYCLES_TARGET:g})")


if __name__ == "__main__":
    main()
