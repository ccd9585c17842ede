"""`mobets report CAMPAIGN_DIR`: a campaign's metrics against each axis, and heat maps of two.

Read from campaign.csv alone (mobets sweep's table): an axis is a column between `run`
and `status`; its points keep the campaign's order. Each figure is a matplotlib Figure on
an Agg canvas, as in figures.py: nothing opens a display.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from mobets.report.runs import ReportError

TABLE_FILE = "campaign.csv"  # mobets.campaign.table.TABLE_FILE: the report reads what sweep wrote
ARM = ("1", "2", "3")


@dataclass(frozen=True)
class Metric:
    column: str
    title: str
    unit: str


METRICS = (
    Metric("steady_rms_mm", "steady RMS error", "mm"),
    Metric("steady_max_mm", "steady max error", "mm"),
    Metric("convergence_time_s", "convergence time", "s"),
    Metric("chattering_arm", "arm chattering (mean of joints 1-3)", "N m/period"),
    Metric("eso_error", "ESO disturbance error", "ratio"),
)
HEAT_METRIC = METRICS[0]


def _viridis_with_grey():
    from matplotlib import colormaps

    return colormaps["viridis"].with_extremes(bad="0.85")  # a run with no value: grey, not a value's colour
MAX_HEAT_PANELS = 6


@dataclass(frozen=True)
class CampaignTable:
    path: Path
    axes: tuple[str, ...]
    points: dict[str, tuple[str, ...]]  # each axis's labels, in the campaign's order
    rows: tuple[dict, ...]

    def value(self, row: dict, column: str) -> float:
        """A metric's value in a row, NaN where the run had none (no observer, not converged)."""
        if column == "chattering_arm":
            return sum(self.value(row, f"chattering_{j}") for j in ARM) / len(ARM)
        text = row.get(column, "")
        try:
            return float(text) if text not in ("", None) else math.nan
        except ValueError:
            return math.nan


def is_campaign(folder: Path) -> bool:
    return (Path(folder) / TABLE_FILE).is_file()


def load_campaign_table(folder: Path) -> CampaignTable:
    import csv

    path = Path(folder) / TABLE_FILE
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            rows = tuple(r for r in reader if r.get("status") == "done")
    except OSError as e:
        raise ReportError(f"{path}: cannot read it ({e.strerror})") from None
    if "run" not in header or "status" not in header:
        raise ReportError(f"{path}: not a campaign table (no run and status columns); mobets sweep writes one")
    axes = tuple(header[header.index("run") + 1:header.index("status")])
    points = {a: tuple(dict.fromkeys(r[a] for r in rows)) for a in axes}
    return CampaignTable(path, axes, points, rows)


def _groups(table: CampaignTable, axes: tuple[str, ...]) -> list[tuple[tuple[str, str], ...]]:
    """Every combination of the given axes' points, as (axis, label) pairs."""
    return [tuple(zip(axes, combo)) for combo in itertools.product(*(table.points[a] for a in axes))]


def _matching(table: CampaignTable, fixed: tuple[tuple[str, str], ...]) -> list[dict]:
    return [r for r in table.rows if all(r[a] == v for a, v in fixed)]


def axis_figure(table: CampaignTable, axis: str):
    """The metrics against one axis's points, a line per combination of the other axes."""
    from matplotlib.figure import Figure

    others = tuple(a for a in table.axes if a != axis and len(table.points[a]) > 1)
    fig = Figure(figsize=(6.5, 2.2 * len(METRICS) + 0.8), dpi=110, layout="constrained")
    axs = fig.subplots(len(METRICS), 1, sharex=True, squeeze=False)[:, 0]
    x = range(len(table.points[axis]))
    for group in _groups(table, others):
        rows = _matching(table, group)
        label = ", ".join(v for _, v in group) or "all runs"
        for ax, metric in zip(axs, METRICS):
            y = [_mean([table.value(r, metric.column) for r in rows if r[axis] == p]) for p in table.points[axis]]
            ax.plot(x, y, marker="o", label=label)
    for ax, metric in zip(axs, METRICS):
        ax.set_ylabel(f"{metric.title}\n[{metric.unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    axs[-1].set_xticks(list(x), table.points[axis], rotation=30, ha="right", fontsize=8)
    axs[-1].set_xlabel(axis)
    axs[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{table.path.parent.name}: the metrics against {axis}")
    return fig


def heat_figure(table: CampaignTable, rows_axis: str, cols_axis: str):
    """HEAT_METRIC over two axes, one panel per combination of the others (or None: too many)."""
    import numpy as np
    from matplotlib.figure import Figure

    others = tuple(a for a in table.axes if a not in (rows_axis, cols_axis) and len(table.points[a]) > 1)
    groups = _groups(table, others)
    if len(groups) > MAX_HEAT_PANELS:
        return None
    cmap = _viridis_with_grey()
    fig = Figure(figsize=(5.5 * len(groups), 0.45 * len(table.points[rows_axis]) + 2.2), dpi=110, layout="constrained")
    for ax, group in zip(fig.subplots(1, len(groups), squeeze=False)[0], groups):
        rows = _matching(table, group)
        grid = [[_mean([table.value(r, HEAT_METRIC.column) for r in rows if r[rows_axis] == a and r[cols_axis] == b])
                 for b in table.points[cols_axis]] for a in table.points[rows_axis]]
        image = ax.imshow(np.ma.masked_invalid(np.array(grid)), cmap=cmap, aspect="auto")
        norm = image.norm
        for (i, j), v in ((ij, grid[ij[0]][ij[1]]) for ij in itertools.product(range(len(grid)), range(len(grid[0])))):
            light = math.isnan(v) or norm(v) > 0.6  # viridis turns yellow: dark text there, and on the grey of n/a
            ax.text(j, i, "n/a" if math.isnan(v) else f"{v:.3g}", ha="center", va="center", fontsize=7,
                    color="black" if light else "white")
        ax.set_xticks(range(len(table.points[cols_axis])), table.points[cols_axis], rotation=30, ha="right", fontsize=8)
        ax.set_yticks(range(len(table.points[rows_axis])), table.points[rows_axis], fontsize=8)
        ax.set_xlabel(cols_axis)
        ax.set_ylabel(rows_axis)
        ax.set_title(", ".join(v for _, v in group) or "all runs", fontsize=9)
        fig.colorbar(image, ax=ax, label=f"{HEAT_METRIC.title} [{HEAT_METRIC.unit}]")
    fig.suptitle(f"{table.path.parent.name}: {HEAT_METRIC.title} (n/a: never converged, or too late for a steady "
                 "window)", fontsize=10)
    return fig


def _mean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


def write_campaign_report(folder: Path, out: Path) -> list[Path]:
    """PNGs (one per axis, one heat map per pair of axes) and report.md; the files written."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    table = load_campaign_table(folder)
    if not table.rows:
        raise ReportError(f"{table.path}: no finished run to report; run mobets sweep first")
    swept = [a for a in table.axes if len(table.points[a]) > 1]
    figures = [(f"against-{_file_name(a)}", f"The metrics against {a}", axis_figure(table, a)) for a in swept]
    for a, b in itertools.combinations(swept, 2):
        fig = heat_figure(table, a, b)
        if fig is not None:
            figures.append((f"heat-{_file_name(a)}-{_file_name(b)}", f"{HEAT_METRIC.title}: {a} by {b}", fig))
    written = []
    for stem, _, fig in figures:
        FigureCanvasAgg(fig)
        path = out / f"{stem}.png"
        fig.savefig(path)
        written.append(path)
    md = out / "report.md"
    md.write_text(_markdown(table, [(title, out / f"{stem}.png") for stem, title, _ in figures]))
    return [*written, md]


def _file_name(axis: str) -> str:
    return "".join(c if c.isalnum() or c in "-." else "_" for c in axis)


def _markdown(table: CampaignTable, figures: list[tuple[str, Path]]) -> str:
    cols = [*table.axes, "converged", "convergence_time_s", "steady_rms_mm", "steady_max_mm", "chattering_arm",
            "eso_error"]
    lines = [f"# mobets report: campaign {table.path.parent.name}", "",
             f"{len(table.rows)} finished runs, from `{table.path}`. Errors are true-state errors "
             "(docs/metrics.md); steady: from one second after convergence to the end.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in table.rows:
        cells = [r[a] for a in table.axes] + [r.get("converged", "")]
        cells += [_fmt(table.value(r, c)) for c in cols[len(table.axes) + 1:]]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for title, path in figures:
        lines += [f"## {title}", "", f"![{title}]({path.name})", ""]
    return "\n".join(lines)


def _fmt(v: float) -> str:
    return "" if math.isnan(v) else f"{v:.3g}"
