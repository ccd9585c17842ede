"""Measure both controllers across loop rates and switching choices, as a Markdown table.

    python tools/results_table.py [--duration S] > table.md

Every run uses the shipped configuration and the default scenario, changing only the
controller, the rate, the boundary layer and the discretization. The reference does not
depend on any of those, so it is built once.
"""

from __future__ import annotations

import argparse
import itertools

from mobets.core.config import load_config, load_scenario, scenario_path
from mobets.metrics import run_metrics
from mobets.core.model import nominal_robot
from mobets.core.reference import build_reference
from mobets.simulate import Simulation

RATES = (250.0, 500.0, 1000.0)
CONTROLLERS = ("nftsm", "eso-nftsm")


def _fmt(x, spec=".3f", none="never") -> str:
    return none if x is None else format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=None, help="seconds per run [default: the trajectory's]")
    args = ap.parse_args()
    base = load_config()
    scenario = load_scenario(scenario_path(base))
    duration = args.duration or base.trajectory.duration_s
    reference = build_reference(base, nominal_robot(base), horizon_s=duration)
    default_layer = base.controller.boundary_layer
    layers = (0.0, default_layer, 0.02)
    cases = [(c, r, layer, "implicit") for layer, r, c in itertools.product(layers, RATES, CONTROLLERS)]
    cases += [(c, 500.0, layer, "explicit") for layer in (0.0, default_layer) for c in CONTROLLERS]
    print("| controller | rate Hz | boundary layer | discretization | ee RMS mm | convergence s | "
          "ee RMS / max after conv. mm | platform max mm | chattering arm N m/period (1, 2, 3) | ESO rel. error |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for controller, rate, layer, disc in cases:
        cc = base.controller.model_copy(update={"boundary_layer": layer, "discretization": disc})
        cfg = base.model_copy(update={"controller": cc})
        result = Simulation(cfg, scenario, controller, duration, rate, reference=reference).run()
        m = run_metrics(result.timeseries, cfg.metrics.convergence_threshold_mm)
        t, c, e = m["tracking"], m["control"], m["eso"]
        chat = ", ".join(f"{x:.2f}" for x in c["chattering"][2:])
        print(f"| {controller} | {rate:g} | {layer:g} | {disc} | {t['ee_rms_mm']:.2f} | "
              f"{_fmt(t['convergence_time_s'])} | {t['ee_rms_mm_after_convergence']:.3f} / {t['ee_max_mm_after_convergence']:.3f} | {t['mp_max_mm']:.3f} | "
              f"{chat} | {_fmt(e['disturbance_rel_rms_error'], none='n/a')} |", flush=True)


if __name__ == "__main__":
    main()
