"""A host that freezes, reproduced exactly: what the loop's own figures say of it, and what
it cost the tracking.

    python bench/virtual_stalls.py [--seeds N] [--duration S]

The loop runs on tests/virtual_host.py's virtual wall clock, against the true robot's
plant moving on through the host's freezes (no emulator, no ptys: the host's timing is
the only thing that differs between rows). Each row: freezes of the given length with
the given time between, over 3 s of the path (from 1.5 s, after convergence), N seeds.
Printed per row, over the seeds: the deadlines missed, the sample-to-torque delay's p50
and p99 (the arm's), the torques held past 1.5 periods (`loop.holds.long`) and the
longest hold, and the end effector's true error over the 3 s (RMS and max). The question
is which of the loop's own figures tells a run that lost the path from one that did not
(docs/loop.md, "Against lock-step").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # the virtual host is the tests' rig
from virtual_host import preemptions, run_virtual  # noqa: E402

from mobets.core.config import load_config  # noqa: E402
from mobets.core.scenario import load_scenario, scenario_path  # noqa: E402
from mobets.loop.rows import columns  # noqa: E402
from mobets.run.deadlines import hold_summary  # noqa: E402

WINDOW_S = (1.5, 4.5)
ROWS = (  # rate, freeze length (s), time between (s)
    (125.0, (1e-3, 3.8e-3), (1e-3, 4e-3)),
    (125.0, (3e-3, 8e-3), (3e-3, 10e-3)),
    (125.0, (4e-3, 10e-3), (4e-3, 12e-3)),
    (125.0, (8e-3, 12e-3), (50e-3, 200e-3)),
    (250.0, (3e-3, 8e-3), (3e-3, 10e-3)),
    (250.0, (4e-3, 10e-3), (4e-3, 12e-3)),
)


def one(cfg, scenario, rate: float, frozen_s, running_s, seed: int, duration_s: float) -> dict:
    """One run; frozen_s None: a quiet host."""
    frozen = [] if frozen_s is None else preemptions(*WINDOW_S, np.random.default_rng(seed), frozen_s=frozen_s,
                                                     running_s=running_s)
    run = run_virtual(cfg, scenario, "eso-nftsm", frozen, rate_hz=rate, duration_s=duration_s)
    c = columns(run.rows)
    holds = hold_summary(c["t"][:, 0], c["hold"][:, 0])
    ages = run.result.stats.summary()["sample_to_torque_us"]["arm"]
    rms, worst = run.ee_between(*WINDOW_S)
    return {"missed": run.result.missed, "age_p50": ages["p50"] / 1e3, "age_p99": ages["p99"] / 1e3,
            "long": holds["long"], "hold_max": holds["max"], "rms": rms, "max": worst}


def span(values, fmt: str) -> str:
    lo, hi = min(values), max(values)
    return format(lo, fmt) if format(lo, fmt) == format(hi, fmt) else f"{format(lo, fmt)}-{format(hi, fmt)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--duration", type=float, default=6.0, help="seconds of the path per run")
    a = ap.parse_args()
    cfg = load_config()
    scenario = load_scenario(scenario_path(cfg))
    print("| rate | freezes (each, and between) | deadlines missed | sample to torque p50 / p99 ms | "
          "torques held past 1.5 periods | longest hold, periods | end effector RMS / max mm |")
    print("|---|---|---|---|---|---|---|")
    quiet = [one(cfg, scenario, rate, None, None, 0, a.duration) for rate in (125.0, 250.0)]
    for rate, q in zip((125.0, 250.0), quiet):
        print(f"| {rate:g} Hz | none | {q['missed']} | {q['age_p50']:.1f} / {q['age_p99']:.1f} | {q['long']} | "
              f"{q['hold_max']:.2f} | {q['rms']:.2f} / {q['max']:.2f} |", flush=True)
    for rate, frozen_s, running_s in ROWS:
        runs = [one(cfg, scenario, rate, frozen_s, running_s, seed, a.duration) for seed in range(1, a.seeds + 1)]
        col = lambda k, fmt: span([r[k] for r in runs], fmt)  # noqa: E731
        print(f"| {rate:g} Hz | {1e3 * frozen_s[0]:g}-{1e3 * frozen_s[1]:g} ms, {1e3 * running_s[0]:g}-"
              f"{1e3 * running_s[1]:g} ms | {col('missed', 'd')} | {col('age_p50', '.1f')} / {col('age_p99', '.1f')} | "
              f"{col('long', 'd')} | {col('hold_max', '.2f')} | {col('rms', '.2f')} / {col('max', '.2f')} |", flush=True)


if __name__ == "__main__":
    main()
