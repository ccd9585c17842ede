"""The figures of docs/controllers.md: what the delay compensation and the pose feedback change.

    python tools/control_figures.py [--out docs/figures] [--rate HZ]

Every run is a lock-step `mobets run --emulate` (deterministic, so the figure is the same
on any machine), ESO-NFTSM, the default scenario:
- delays: no delay; a real-time loop's delays played (--latency-ms 0.5,2.5: the servos'
  state 0.5 ms old at each tick, the torque acting 2.5 ms after it) with the measurements
  taken as they come (loop.compensate_latency = false); the same, compensated;
- pose feedback: the wheels 0.5 rad off theta_d(0), so that the approach aligns their
  reference and the platform starts 0.19 rad off its heading, with and without
  trajectory.pose_feedback_gain.
Each panel is the end effector's error |P_e - P_d| from the emulator's ground truth.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mobets.timeseries import read_csv  # noqa: E402

ALIGNED = "initial_offset.theta_rad=[0.5,-0.5,0.05,-0.05,0.05]"


def lockstep(rate: float, *args: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, |P_e - P_d| in mm) of one lock-step run."""
    exe = Path(sys.executable).parent / "mobets"
    with tempfile.TemporaryDirectory(prefix="mobets-figure-") as out:
        subprocess.run([str(exe), "run", "--emulate", "--lockstep", "--viewer", "none", "--no-figures",
                        "--rate", str(rate),
                        "--out", out, *args], check=True, capture_output=True)
        ts = read_csv(Path(out) / "timeseries.csv")
    return ts.time, 1e3 * np.linalg.norm(ts["P_e"][:, :3] - ts["P_d"][:, :3], axis=1)


def panel(ax, runs: list[tuple[str, tuple[np.ndarray, np.ndarray]]], title: str) -> None:
    for label, (t, e) in runs:
        after = t > 2.0
        ax.plot(t, e, lw=0.8, label=f"{label} (after 2 s: RMS {np.sqrt(np.mean(e[after] ** 2)):.2f} mm)")
    ax.set_yscale("log")
    ax.set_ylim(0.01, max(200.0, 2.0 * max(float(e.max()) for _, (_, e) in runs)))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|P_e - P_d| [mm]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    ap.add_argument("--rate", type=float, default=250.0)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    delays = ("--latency-ms", "0.5,2.5")
    fig, ax = plt.subplots(figsize=(9, 4.5))
    panel(ax, [("no delay", lockstep(args.rate)),
               ("delays, measurements as taken", lockstep(args.rate, *delays, "--set", "loop.compensate_latency=false")),
               ("delays, compensated", lockstep(args.rate, *delays))],
          f"Lock-step at {args.rate:g} Hz with a real-time loop's delays (read 0.5 ms, write 2.5 ms)")
    fig.tight_layout()
    fig.savefig(args.out / "delays.png", dpi=110)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    panel(ax, [("joint-space reference only", lockstep(args.rate, "--set", ALIGNED, "--set",
                                                        "trajectory.pose_feedback_gain=0")),
               ("pose fed back from odometry", lockstep(args.rate, "--set", ALIGNED))],
          "A 0.19 rad heading error at the start (the wheels' reference aligned to them)")
    fig.tight_layout()
    fig.savefig(args.out / "pose_feedback.png", dpi=110)
    print(f"wrote {args.out / 'delays.png'} and {args.out / 'pose_feedback.png'}")


if __name__ == "__main__":
    main()
