"""Can this machine keep real time at all? A thread's wake-up lateness on a fixed grid.

    python bench/wakeup_latency.py [--seconds S] [--period-ms P] [--priority N] [--json]

A cyclictest in Python: one thread at SCHED_FIFO (the emulator's physics' priority, 45,
unless told) sleeps to each point of a grid of P ms (the physics' 1 ms frame) for S
seconds, and records how late each wake-up was. Nothing else of mobets runs. The
emulator's physics is such a thread: when the machine itself holds it back by more than
`emulator.max_lag_ms`, `mobets run --emulate` ends the run as no real-time test, and no
--rate, however low, can help. So the figures are said against that bound: how often a
wake-up passed it, and the chance that a run of the README's 4 s (and of 10 s) meets one.

The hypervisor's share of the CPUs over the same seconds (/proc/stat's steal, on Linux)
says whether the stalls are the VM's: a stall of a thread with a core to itself and a
real-time priority is the machine's, not the program's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from mobets.core.config import load_config

PHYSICS_PRIORITY = 45  # mobets/emulation.py's PHYSICS_FIFO_PRIORITY
RUNS_S = (4.0, 10.0)  # the README's main command, and the trajectory's whole 10 s


def cpu_times() -> list[int] | None:
    """The machine's CPU time counters (user ... steal), or None off Linux."""
    try:
        return [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except OSError:
        return None


def shares(before: list[int] | None, after: list[int] | None) -> dict[str, float] | None:
    """Each counter's share of the CPU time between two readings."""
    if before is None or after is None:
        return None
    d = [b - a for a, b in zip(before, after)]
    total = sum(d) or 1
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    return {n: v / total for n, v in zip(names, d)}


def enter_fifo(priority: int) -> str | None:
    """SCHED_FIFO for this thread; why not, if refused."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return None
    except (PermissionError, OSError, AttributeError) as e:
        return f"SCHED_FIFO {priority} refused ({getattr(e, 'strerror', None) or e}): measured at SCHED_OTHER"


def lateness(seconds: float, period_s: float) -> np.ndarray:
    """How late (s) each wake-up on the grid start + k period came."""
    n = max(1, int(seconds / period_s))
    late = np.empty(n)
    start = time.monotonic()
    for k in range(n):
        due = start + (k + 1) * period_s
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        late[k] = time.monotonic() - due
    return late


def summary(late_s: np.ndarray, seconds: float, bound_ms: float) -> dict:
    ms = 1e3 * late_s
    over = int((ms > bound_ms).sum())
    rate = over / seconds  # wake-ups past the bound per second
    return {
        "wakeups": len(ms), "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
        "p99_9_ms": float(np.percentile(ms, 99.9)), "max_ms": float(ms.max()),
        "bound_ms": bound_ms, "over_bound": over, "over_bound_per_s": rate,
        # past the bound at random at that rate: the chance a run of D s meets one
        "chance_a_run_passes_the_bound": {f"{d:g}s": 1.0 - math.exp(-rate * d) for d in RUNS_S},
    }


def report(r: dict) -> str:
    lines = [f"wake-up lateness over {r['wakeups']} wake-ups of {r['period_ms']:g} ms at {r['scheduling']}: "
             f"p50 {r['p50_ms']:.3f}, p99 {r['p99_ms']:.3f}, p99.9 {r['p99_9_ms']:.3f}, max {r['max_ms']:.2f} ms"]
    chance = ", ".join(f"{d}: {100 * p:.0f} %" for d, p in r["chance_a_run_passes_the_bound"].items())
    lines.append(f"past emulator.max_lag_ms = {r['bound_ms']:g}: {r['over_bound']} ({r['over_bound_per_s']:.2f} per s); "
                 f"the chance that a real-time run meets one: {chance}")
    if r["cpu"] is not None:
        c = r["cpu"]
        lines.append(f"the machine meanwhile: idle {100 * c['idle']:.0f} %, steal {100 * c['steal']:.1f} % "
                     "(the hypervisor's), user+nice+system "
                     f"{100 * (c['user'] + c['nice'] + c['system']):.0f} %")
    chance_4s = r["chance_a_run_passes_the_bound"]["4s"]
    if r["over_bound"] == 0:
        verdict = "this machine held the bound on its own over these seconds"
    else:
        verdict = (f"this machine stalls past the bound on its own ({100 * chance_4s:.0f} % of 4 s runs would meet "
                   "one): such a run ends by emulator_lag whatever its --rate; use --lockstep, or a quieter machine")
    lines.append(f"verdict: {verdict}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--priority", type=int, default=PHYSICS_PRIORITY)
    ap.add_argument("--json", action="store_true", help="the figures as one JSON object")
    args = ap.parse_args()
    refused = enter_fifo(args.priority)
    before = cpu_times()
    late = lateness(args.seconds, args.period_ms / 1e3)
    cpu = shares(before, cpu_times())
    r = {"period_ms": args.period_ms, "scheduling": refused or f"SCHED_FIFO {args.priority}",
         **summary(late, args.seconds, load_config().emulator.max_lag_ms), "cpu": cpu}
    print(json.dumps(r, indent=2) if args.json else report(r))


if __name__ == "__main__":
    main()
