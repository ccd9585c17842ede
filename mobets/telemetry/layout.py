"""What the live view and the reports plot: the paper's figures, as data.

Both the Rerun blueprint (telemetry/rerun_sink.py) and the static report (mobets/report/)
are drawn from these tables, so the live view and the PNGs show the same panels under the
same names. Nothing here imports rerun or matplotlib.

A Series names a column of the run's timeseries (mobets/timeseries.py FIELDS) or of the
derived errors below, one element of it, and the scale to plot it at (1000: m -> mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobets.timeseries import FIELDS, JOINTS, PLATFORM, POSE, Timeseries

JOINT_LABELS = ("wheel R", "wheel L", "joint 1", "joint 2", "joint 3")
EE_AXES = ("X", "Y", "Z", "phi")
PLATFORM_AXES = ("x_v", "y_v", "phi_v")


DERIVED_FIELDS: dict[str, tuple[str, ...]] = {"ee_error": POSE, "platform_error": PLATFORM, "joint_error": JOINTS}
ELEMENTS: dict[str, tuple[str, ...]] = {**FIELDS, **DERIVED_FIELDS}


@dataclass(frozen=True)
class Series:
    label: str  # the legend's text
    column: str  # a timeseries field, or a derived one (see derived_columns)
    index: int  # the element of that field
    scale: float = 1.0
    style: str = "actual"  # "desired" | "actual" | "error" | "estimate" | "truth": colour and dash

    @property
    def entity(self) -> str:
        """Where the live view logs it (at this scale): one entity per plotted line."""
        return f"plots/{self.column}/{ELEMENTS[self.column][self.index]}"


@dataclass(frozen=True)
class Panel:
    title: str
    unit: str  # the y axis' unit, as printed
    series: tuple[Series, ...]

    @property
    def key(self) -> str:
        return self.title.lower().replace(" ", "_").replace("/", "_")


@dataclass(frozen=True)
class Figure:
    name: str  # file stem of the PNG, and the live view's tab
    title: str
    panels: tuple[Panel, ...]
    columns: int = 1  # panels per row in the PNG


def _pair(col_d: str, col: str, i: int, label: str, scale: float = 1.0) -> tuple[Series, ...]:
    return (Series(f"{label} desired", col_d, i, scale, "desired"), Series(f"{label} actual", col, i, scale, "actual"))


_EE_UNITS = ("m", "m", "m", "rad")
_EE_ERR = (("mm", 1e3), ("mm", 1e3), ("mm", 1e3), ("mrad", 1e3))
_PF_UNITS = ("m", "m", "rad")
_PF_ERR = (("mm", 1e3), ("mm", 1e3), ("mrad", 1e3))

FIGURES: tuple[Figure, ...] = (
    Figure("fig04_cartesian_tracking", "Fig. 4: end-effector tracking, desired against actual", tuple(
        Panel(f"end effector {a}", u, _pair("P_d", "P_e", i, a)) for i, (a, u) in enumerate(zip(EE_AXES, _EE_UNITS))
    ), columns=2),
    Figure("fig05_cartesian_errors", "Fig. 5: end-effector tracking errors", tuple(
        Panel(f"end effector error {a}", u, (Series(f"e_{a}", "ee_error", i, k, "error"),))
        for i, (a, (u, k)) in enumerate(zip(EE_AXES, _EE_ERR))
    ), columns=2),
    Figure("fig06_platform_tracking", "Fig. 6: platform pose, desired against actual", tuple(
        Panel(f"platform {a}", u, _pair("pose_d", "pose", i, a)) for i, (a, u) in enumerate(zip(PLATFORM_AXES, _PF_UNITS))
    )),
    Figure("fig07_platform_errors", "Fig. 7: platform pose errors", tuple(
        Panel(f"platform error {a}", u, (Series(f"e_{a}", "platform_error", i, k, "error"),))
        for i, (a, (u, k)) in enumerate(zip(PLATFORM_AXES, _PF_ERR))
    )),
    Figure("fig09_joint_tracking", "Fig. 9: joint tracking, desired against actual", tuple(
        Panel(f"{lab} angle", "rad", _pair("theta_d", "theta", i, lab)) for i, lab in enumerate(JOINT_LABELS)
    ), columns=2),
    Figure("fig10_joint_errors", "Fig. 10: joint tracking errors", tuple(
        Panel(f"{lab} error", "mrad", (Series(f"e_{lab}", "joint_error", i, 1e3, "error"),))
        for i, lab in enumerate(JOINT_LABELS)
    ), columns=2),
    Figure("fig11_torques", "Fig. 11: control torques", tuple(
        Panel(f"{lab} torque", "N m", (Series(f"tau {lab}", "tau", i),)) for i, lab in enumerate(JOINT_LABELS)
    ), columns=2),
    Figure("extra_eso_disturbance", "ESO estimate against the true total disturbance f", tuple(
        Panel(f"{lab} disturbance", "N m / (kg m^2)", (Series(f"x3_hat {lab}", "x3_hat", i, 1.0, "estimate"),
                                                      Series(f"f {lab}", "f", i, 1.0, "truth")))
        for i, lab in enumerate(JOINT_LABELS)
    ), columns=2),
    Figure("extra_sliding_variable", "Sliding variable s", tuple(
        Panel(f"{lab} s", "rad/s", (Series(f"s {lab}", "s", i),)) for i, lab in enumerate(JOINT_LABELS)
    ), columns=2),
    Figure("extra_loop_health", "Control loop health", (
        Panel("deadline lateness", "us", (Series("lateness", "loop", 0, 1e6),)),
        Panel("missed deadlines", "periods skipped", (Series("skipped", "loop", 2),)),
        Panel("torque held", "periods", (Series("hold", "loop", 3),)),
        Panel("bus: fresh reads", "1 = fresh, 0 = failed, held", (Series("fresh", "loop", 1),)),
    )),
)

# Fig. 8 is a path, not a time plot: the end effector in 3D and the platform in the plane.
PATHS = {
    "ee": ("P_d", "P_e", slice(0, 3)),  # desired column, actual column, the x, y, z elements
    "platform": ("pose_d", "pose", slice(0, 2)),
}
PATH_FIGURE = ("fig08_paths", "Fig. 8: end-effector path in 3D and platform path in the plane")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def derived_columns(ts: Timeseries) -> dict[str, np.ndarray]:
    """The tracking errors, desired minus actual; angles wrapped to (-pi, pi]."""
    ee = ts["P_d"] - ts["P_e"]
    ee[:, 3] = _wrap(ee[:, 3])
    pf = ts["pose_d"] - ts["pose"]
    pf[:, 2] = _wrap(pf[:, 2])
    return {"ee_error": ee, "platform_error": pf, "joint_error": ts["theta_d"] - ts["theta"]}


def all_columns(ts: Timeseries) -> dict[str, np.ndarray]:
    """Every column a Series may name, (rows, width) each."""
    cols = {name: ts[name] for name in ts.columns}
    cols.update(derived_columns(ts))
    return cols


def all_series() -> list[Series]:
    """Each plotted line once (some appear in two figures)."""
    seen: dict[str, Series] = {}
    for fig in FIGURES:
        for panel in fig.panels:
            for s in panel.series:
                if seen.setdefault(s.entity, s).scale != s.scale:
                    raise AssertionError(f"{s.entity} is plotted at two scales")
    return list(seen.values())


assert len(JOINTS) == len(JOINT_LABELS)
