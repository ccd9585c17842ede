"""A soak: `mobets run --emulate` in real time for a long time on a lossy link (not in CI).

    python bench/soak.py [--minutes 10] [--rate 250] [--drop 0.01] [--every 10] [--set KEY=VALUE ...]

One run, by default 10 minutes at 250 Hz with 1 % of the replies lost on both buses. Every
`--every` seconds it samples each process of the run (the parent, the loop's process, the
emulator and its physics and wheels processes): resident memory (RSS) and open file
descriptors, from /proc. At the end it prints them at the start and the end (and the
growth per minute), the bus's counters, the loop's health, the emulator's lag, and
whether tracking held: converged, and RMS and max after convergence. A leak shows as RSS
or descriptors that keep growing; a link the run cannot ride out, as a safe stop.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PAGE_KB = 4


def children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def tree(pid: int) -> dict[int, str]:
    """pid -> a name for every process of the run: the parent, the loop (its spawned
    child), the emulator and the emulator's children (its physics and wheel boards)."""
    out, todo = {}, [(pid, None)]
    while todo:
        p, parent = todo.pop()
        try:
            cmd = Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "resource_tracker" in cmd:
            continue
        if parent is None:
            name = "parent"
        elif " emulate " in cmd:
            name = "emulator"
        else:
            name = "loop" if parent == "parent" else f"{parent} child {p}"
        out[p] = name
        todo += [(c, name) for c in children(p)]
    return out


def sample(pid: int) -> tuple[int, int] | None:
    """(RSS in kB, open descriptors), or None once the process is gone."""
    try:
        rss = int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE_KB
        fds = len(list(Path(f"/proc/{pid}/fd").iterdir()))
    except OSError:
        return None
    return rss, fds


def soak(minutes: float, rate: float, drop: float, every: float, overrides: list[str]) -> int:
    out = Path(tempfile.mkdtemp(prefix="mobets-soak-"))
    exe = Path(sys.executable).parent / "mobets"
    args = [str(exe), "run", "--emulate", "--viewer", "none", "--no-figures", "--rate", str(rate),
            "--duration", str(60 * minutes),
            "--fault", f"drop:bus=dynamixel,p={drop}", "--fault", f"drop:bus=can,p={drop}", "--out", str(out)]
    for o in overrides:
        args += ["--set", o]
    print("$", " ".join(args[1:]), flush=True)
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    series: dict[str, list[tuple[float, int, int]]] = {}
    began = time.monotonic()
    while proc.poll() is None:
        for pid, name in tree(proc.pid).items():
            got = sample(pid)
            if got is not None:
                series.setdefault(name, []).append((time.monotonic() - began, *got))
        time.sleep(every)
    stderr = proc.stderr.read()
    print(f"exit {proc.returncode} after {time.monotonic() - began:.0f} s; output in {out}")
    for line in stderr.strip().splitlines()[-5:]:
        print("  stderr:", line)
    report_processes(series)
    report_run(out)
    return proc.returncode


def report_processes(series: dict[str, list[tuple[float, int, int]]]) -> None:
    print(f"{'process':>16}  {'RSS first/last MB':>18}  {'MB per min':>10}  {'fds first/last':>14}  samples")
    for name, s in sorted(series.items()):
        if len(s) < 3:
            continue
        (t0, r0, f0), (t1, r1, f1) = s[1], s[-1]  # from the second sample: the first is mid-start-up
        per_min = (r1 - r0) / 1024 / max((t1 - t0) / 60, 1e-9)
        print(f"{name:>16}  {r0 / 1024:8.1f} / {r1 / 1024:<8.1f}  {per_min:10.2f}  {f0:6d} / {f1:<6d}  {len(s)}")


def report_run(out: Path) -> None:
    try:
        m = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError) as e:
        print(f"no metrics.json ({e})")
        return
    t, loop, bus = m.get("tracking", {}), m.get("loop", {}), m.get("bus", {})
    print(f"exit: {m['exit']} ({m['exit_code']}): {m['exit_reason']}")
    print(f"tracking: converged at {t.get('convergence_time_s')} s; after convergence RMS "
          f"{t.get('ee_rms_mm_after_convergence')} mm, max {t.get('ee_max_mm_after_convergence')} mm "
          f"({m.get('tracking_source')})")
    print(f"loop: {loop.get('ticks')} ticks, {loop.get('missed')} missed, achieved {loop.get('achieved_rate_hz')} Hz, "
          f"lateness {loop.get('lateness_us')} us, telemetry dropped {loop.get('telemetry_dropped')}")
    print(f"bus: transactions {bus.get('transactions')}, retries {bus.get('retries')}, timeouts {bus.get('timeouts')}, "
          f"crc errors {bus.get('crc_errors')}, wheel replies held {bus.get('wheel_replies_late')}")
    print(f"emulator lag (ms): {m.get('emulator', {}).get('realtime_lag_ms')}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=250.0)
    p.add_argument("--drop", type=float, default=0.01, help="replies lost on each bus, a probability")
    p.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="passed to mobets run, e.g. emulator.max_lag_ms=50 on a machine that stalls")
    a = p.parse_args()
    return soak(a.minutes, a.rate, a.drop, a.every, a.overrides)


if __name__ == "__main__":
    sys.exit(main())
