"""The short table a run prints when it ends."""

from __future__ import annotations

from pathlib import Path

JOINT_NAMES = ("R", "L", "1", "2", "3")


def _per_joint(values, fmt: str) -> str:
    return "  ".join(f"{n} {format(v, fmt)}" for n, v in zip(JOINT_NAMES, values))


def _steady(steady: dict) -> str:
    if steady["rms_mm"] is None:
        return "n/a (not converged)" if steady["from_s"] is None else f"n/a (the run ends before {steady['from_s']:.2f} s)"
    return f"RMS {steady['rms_mm']:.3f} mm, max {steady['max_mm']:.3f} mm (from {steady['from_s']:.2f} s)"


def summary_table(m: dict, out_dir: Path) -> str:
    t, c, e = m["tracking"], m["control"], m["eso"]
    tc = t["convergence_time_s"]
    rows = [
        ("exit", f"{m['exit']} ({m['exit_reason']})"),
        ("end-effector RMS error", f"{t['ee_rms_mm']:.3f} mm"),
        ("convergence time", "never" if tc is None else f"{tc:.3f} s"),
        ("error after convergence", f"RMS {t['ee_rms_mm_after_convergence']:.3f} mm, max {t['ee_max_mm_after_convergence']:.3f} mm"),
        ("steady error", _steady(t["steady"])),
        ("platform max error", f"{t['mp_max_mm']:.3f} mm"),
        ("joint RMS error [rad]", _per_joint(t["joint_rms_rad"], ".2e")),
        ("torque RMS [N m]", _per_joint(c["torque_rms"], ".3f")),
        ("chattering [N m/period]", _per_joint(c["chattering"], ".3f")),
        ("ESO rel. disturbance error", "n/a (no observer)" if e["disturbance_rel_rms_error"] is None
         else f"{e['disturbance_rel_rms_error']:.3f}"),
    ]
    if "simulation" in m:
        s = m["simulation"]
        rows.append(("wall time", f"{s['wall_time_s']:.2f} s ({s['real_time_factor']:.1f}x real time)"))
    width = max(len(k) for k, _ in rows)
    head = f"mobets {m['mode']}: {m['controller']} at {m['rate_hz']:g} Hz, {m['duration_s']:g} s, scenario '{m.get('scenario', '?')}'"
    return "\n".join([head] + [f"  {k.ljust(width)}  {v}" for k, v in rows] + [f"  {'written to'.ljust(width)}  {out_dir}"])
