"""The control loop's cost of telemetry per tick, with and without Rerun behind the ring.

    python bench/telemetry_cost.py [--seconds S] [--rate HZ]

A producer process stands in for the loop: on absolute deadlines at the control rate it
fills one row of the loop's layout (mobets/loop/rows.py) and pushes it into the shared-
memory ring, timing only the push, which is all the loop does for telemetry. The parent
stands in for `mobets run`: every 20 ms it drains the ring and, depending on the row,
- "drain only": keeps the rows (what timeseries.csv needs);
- "rerun": also hands them to RerunTelemetry (viewer none: the .rrd file only), whose
  worker thread turns them into send_columns batches;
- "stalled": never drains, so the ring fills and every push is a counted drop.
Reported: the push's p50/p99/max (us) and its share of the control period, rows dropped,
and the parent's CPU (drain, Rerun worker) as a share of one core.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mobets.core.config import load_config
from mobets.loop.rows import SLICES, WIDTH
from mobets.telemetry.ring import TelemetryRing

RING_SECONDS = 2.0  # as mobets run sizes it


def _row(k: int, rate: float) -> np.ndarray:
    row = np.zeros(WIDTH)
    t = k / rate
    row[SLICES["t"]] = t
    row[SLICES["mono"]] = time.monotonic()
    row[SLICES["fresh"]] = 1.0
    row[SLICES["theta_meas"]] = row[SLICES["theta_d"]] = 0.1 * np.sin(t + np.arange(5))
    row[SLICES["pose_odom"]] = row[SLICES["pose_d"]] = (0.1 * t, 0.0, 0.0)
    row[SLICES["P_d"]] = (0.1 * t + 0.5, 0.0, 0.4, 0.0)
    return row


def _producer(name: str, capacity: int, rate: float, n: int, conn) -> None:
    ring = TelemetryRing.attach(name, capacity, WIDTH)
    costs = np.empty(n)
    period = 1.0 / rate
    t0 = time.monotonic() + 0.1
    for k in range(n):
        row = _row(k, rate)  # the loop builds its row anyway; only the push is telemetry's
        while (left := t0 + k * period - time.monotonic()) > 0:
            time.sleep(min(left, 0.001))
        a = time.perf_counter_ns()
        ring.push(row)
        costs[k] = (time.perf_counter_ns() - a) / 1e3
    conn.send((costs, ring.dropped))
    ring.close()


def one(mode: str, seconds: float, rate: float) -> dict:
    n = int(seconds * rate)
    ring = TelemetryRing.create(max(256, int(RING_SECONDS * rate)), WIDTH)
    telemetry = None
    if mode == "rerun":
        from mobets.telemetry.rerun_sink import RerunTelemetry
        from mobets.telemetry.viewer import ViewerSpec

        out = Path(tempfile.mkdtemp(prefix="mobets-bench-rrd-"))
        telemetry = RerunTelemetry(out, ViewerSpec("none"), run_name="bench", cfg=load_config(), rate_hz=rate)
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_producer, args=(ring.name, ring.capacity, rate, n, child))
    cpu0, kept = time.process_time(), 0
    proc.start()
    wall0 = time.monotonic()
    while not parent.poll():
        if mode != "stalled":
            rows = ring.pop()
            kept += len(rows)
            if telemetry is not None and len(rows):
                telemetry.submit_rows(rows)
        time.sleep(0.02)
    costs, dropped = parent.recv()
    proc.join()
    kept += len(ring.pop()) if mode != "stalled" else 0
    extra = {}
    if telemetry is not None:
        result = telemetry.close()
        extra = {"rrd_mb": Path(result["rrd"]).stat().st_size / 1e6, "viewer_dropped": result["dropped_rows"]}
        shutil.rmtree(out, ignore_errors=True)
    cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    ring.close()
    return {"mode": mode, "p50": float(np.percentile(costs, 50)), "p99": float(np.percentile(costs, 99)),
            "max": float(costs.max()), "period_us": 1e6 / rate, "dropped": dropped, "kept": kept, "n": n,
            "parent_cpu": cpu, **extra}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=500.0)
    args = ap.parse_args()
    rows = [one(m, args.seconds, args.rate) for m in ("drain only", "rerun", "stalled")]
    print(f"| consumer | push p50 µs | p99 µs | max µs | p99 / period ({1e6 / args.rate:.0f} µs) | rows dropped "
          f"(of {rows[0]['n']}) | parent CPU (% of a core) | run.rrd MB |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        rrd = f"{r['rrd_mb']:.1f}" if "rrd_mb" in r else "—"
        print(f"| {r['mode']} | {r['p50']:.2f} | {r['p99']:.2f} | {r['max']:.1f} | {r['p99'] / r['period_us']:.4f} | "
              f"{r['dropped']} | {100 * r['parent_cpu']:.1f} | {rrd} |")
    base, rerun = rows[0], rows[1]
    print(f"\nWith Rerun behind the ring, the loop's push p99 is {rerun['p99'] / base['p99']:.2f}x the drain-only one.",
          file=sys.stdout)


if __name__ == "__main__":
    main()
