"""The control loop on the emulator in real time, beside lock-step, at 250 and 500 Hz.

    python bench/loop_rates.py [--rates 250 500] [--runs 3] [--duration S] [--no-wire-time]
                               [--controllers eso-nftsm nftsm] [--link serial|xbee] [--scenario TOML]

Each row is one `mobets run --emulate` (by default ESO-NFTSM, the default scenario, the
serial link; over `--link xbee` the rate is the link's own, 25 Hz, unless --rates), read from its
metrics.json: the achieved rate against the target and against the bytes-on-wire limit
of the arm's bus (a Sync Read of 3 x 10 bytes and a Sync Write of 3 x 2 bytes at 1 Mbps:
103 bytes, 1.03 ms, 971 Hz), the deadlines missed, the read's time, the emulated robot's
lag behind the wall clock, each process's share of a core, and the tracking: a real-time
figure means little without it. One `--lockstep` run per rate is the reference a
real-time run should reach; its row is printed first.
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
PROCESSES = ("loop", "emulator", "wheels", "physics", "parent")


def one(rate: float, duration: float | None, lockstep: bool, wire_time: bool, controller: str = "eso-nftsm",
        link: str = "serial", scenario: str | None = None) -> dict:
    exe = Path(sys.executable).parent / "mobets"
    # A campaign runs dozens of these: each run's folder goes once its metrics are read.
    with tempfile.TemporaryDirectory(prefix="mobets-bench-") as out:
        args = [str(exe), "run", "--emulate", "--viewer", "none", "--no-figures", "--rate", str(rate), "--out", out,
                "--controller", controller, "--link", link]
        args += ["--duration", str(duration)] if duration else []
        args += ["--scenario", scenario] if scenario else []
        args += ["--lockstep"] if lockstep else []
        args += [] if wire_time else ["--no-wire-time"]
        proc = subprocess.run(args, check=False, capture_output=True, text=True)
        m = json.loads((Path(out) / "metrics.json").read_text())
    return {"rate": rate, "lockstep": lockstep, "code": proc.returncode, "label": f"{controller}, {link}", **m}


def _f(x, fmt: str = ".0f") -> str:
    return "n/a" if x is None else format(x, fmt)


def row(r: dict) -> str:
    loop, tr = r["loop"], r.get("tracking", {})
    late, read = loop.get("lateness_us") or {}, (loop.get("sections_us") or {}).get("read", {})
    hz = loop.get("achieved_rate_hz")
    lag = (r.get("emulator") or {}).get("realtime_lag_ms") or {}
    cpu = r.get("cpu_percent_by_process") or {}
    deadlines = loop["ticks"] + loop["missed"]
    missed = f"{loop['missed']} ({100 * loop['missed'] / deadlines:.1f} %)" if deadlines else "n/a"
    mode = "lock-step" if r["lockstep"] else "real time"
    converged = f"{tr['convergence_time_s']:.2f} s" if tr.get("converged") else "never"
    return (f"| {r['label']} | {r['rate']:g} | {mode} | {_f(hz, '.1f')} | {_f(hz / LIMIT_HZ if hz else None, '.2f')} | {missed} | "
            f"{_f(late.get('p50'))} / {_f(late.get('p99'))} / {_f(late.get('max'))} | "
            f"{_f(read.get('p50'))} / {_f(read.get('p99'))} | "
            f"{_f(lag.get('p50'), '.2f')} / {_f(lag.get('p99'), '.2f')} / {_f(lag.get('max'), '.2f')} | "
            f"{_f(lag.get('sample_age_max'), '.2f')} ({lag.get('samples_caught_up', 'n/a')}) | "
            f"{' / '.join(_f(cpu.get(p)) for p in PROCESSES)} | "
            f"{_f(tr.get('ee_rms_mm'), '.2f')} | {converged} | {_f(tr.get('ee_rms_mm_after_convergence'), '.2f')} / "
            f"{_f(tr.get('ee_max_mm_after_convergence'), '.2f')} | {r['exit']} ({r['code']}) |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=None, help="[default: 250 500; 25 over xbee]")
    ap.add_argument("--controllers", nargs="+", default=["eso-nftsm"])
    ap.add_argument("--link", choices=("serial", "xbee"), default="serial")
    ap.add_argument("--scenario", default=None)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="seconds [default: the trajectory's, 10 s]")
    ap.add_argument("--no-wire-time", action="store_true")
    args = ap.parse_args()
    rates = args.rates or ([25.0] if args.link == "xbee" else [250.0, 500.0])
    print(f"| controller, link | Hz | mode | achieved Hz | / wire limit ({LIMIT_HZ:.0f} Hz) | missed (of deadlines) | "
          "lateness p50 / p99 / max µs | read p50 / p99 µs | physics lag p50 / p99 / max ms | "
          "oldest sample ms (samples integrated on) | "
          f"CPU % {' / '.join(PROCESSES)} | ee RMS mm | converged | after convergence RMS / max mm | exit |")
    print("|---" * 15 + "|")
    for controller in args.controllers:
        for rate in rates:
            for lockstep in (True,) + (False,) * args.runs:  # the lock-step reference first
                r = one(rate, args.duration, lockstep, not args.no_wire_time, controller, args.link, args.scenario)
                print(row(r), flush=True)


if __name__ == "__main__":
    main()
