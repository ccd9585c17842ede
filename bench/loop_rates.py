"""The control loop on the emulator at 250, 500 and 1000 Hz, with and without wire time.

    python bench/loop_rates.py [--duration S]

Each row is one `mobets run --emulate` in real time (ESO-NFTSM). Reported from its
metrics.json: the achieved rate, deadline lateness p50/p99/max, missed deadlines, the
loop process's CPU, and the ratio of the achieved rate to the bytes-on-wire limit of the
arm's bus (one Sync Read of 3 x 10 bytes and one Sync Write of 3 x 2 bytes at 1 Mbps:
103 bytes, 1.03 ms, 971 Hz). "wire time off" removes the emulator's model of it, which
leaves the host's own cost, the ptys and the wheel boards' bus.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

DXL_CYCLE_BYTES = (14 + 3) + 3 * (11 + 10) + (14 + 3 * 3)
BAUD = 1_000_000
LIMIT_HZ = BAUD / (10 * DXL_CYCLE_BYTES)


def one(rate: float, wire_time: bool, duration: float) -> dict:
    out = Path(tempfile.mkdtemp(prefix="mobets-bench-"))
    exe = Path(sys.executable).parent / "mobets"
    args = [str(exe), "run", "--emulate", "--rate", str(rate), "--duration", str(duration), "--out", str(out)]
    if not wire_time:
        args.append("--no-wire-time")
    proc = subprocess.run(args, capture_output=True, text=True)
    m = json.loads((out / "metrics.json").read_text())
    loop = m["loop"]
    return {"rate": rate, "wire": wire_time, "exit": m["exit"], "code": proc.returncode, **loop}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=4.0)
    args = ap.parse_args()
    print(f"| target Hz | wire time | achieved Hz | achieved / wire limit ({LIMIT_HZ:.0f} Hz) | missed | "
          "lateness p50 / p99 / max µs | read p50 / p99 µs | compute p50 µs | CPU % | dropped | exit |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for rate in (250.0, 500.0, 1000.0):
        for wire in (True, False):
            r = one(rate, wire, args.duration)
            late, sec = r["lateness_us"] or {}, r["sections_us"] or {}
            read, comp = sec.get("read", {}), sec.get("compute", {})
            f = lambda x: "n/a" if x is None else f"{x:.0f}"  # noqa: E731
            print(f"| {rate:g} | {'on' if wire else 'off'} | {r['achieved_rate_hz']:.1f} | "
                  f"{r['achieved_rate_hz'] / LIMIT_HZ:.2f} | {r['missed']} | "
                  f"{f(late.get('p50'))} / {f(late.get('p99'))} / {f(late.get('max'))} | "
                  f"{f(read.get('p50'))} / {f(read.get('p99'))} | {f(comp.get('p50'))} | {r['cpu_percent']:.0f} | "
                  f"{r['telemetry_dropped']} | {r['exit']} |", flush=True)


if __name__ == "__main__":
    main()
