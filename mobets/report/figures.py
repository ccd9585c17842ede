"""The paper's figures as PNGs, drawn from the tables of mobets/telemetry/layout.py.

The only module of the report that imports matplotlib. It never touches pyplot: each
figure is a matplotlib.figure.Figure on an Agg canvas, so nothing opens a display and no
global backend or figure state is changed in the calling process.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure as MplFigure

from mobets.report.beside import BesideError, run_beside, spare_cpus
from mobets.report.runs import ReportError, Run
from mobets.telemetry import layout

NO_DATA = "no data in these runs"
DESIRED_COLOUR = "black"
# tab10 without its grey (the truth's tint): one colour per run, the same in every figure.
RUN_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")
_GREY = (0.45, 0.45, 0.45)


@dataclass(frozen=True)
class FigureStyle:
    panel_width_in: float = 6.0
    panel_height_in: float = 2.5
    header_in: float = 0.9  # the title above the panels and the legend below them
    dpi: int = 110
    max_points: int = 20_000  # per line; longer series are decimated for plotting
    t_min_s: float | None = 0.0  # ticks before this (mobets run's approach, t < 0) are left out; None keeps all
    font_size: float = 9.0
    steady_after_s: float = 1.0  # error panels zoom in on t >= this (the transient is ~0.3 s here)


@dataclass(frozen=True)
class RunData:
    """One run as plotted: its label and colour, the time, every column a Series may name."""

    label: str
    colour: str
    time: np.ndarray
    columns: dict[str, np.ndarray]

    def values(self, series: layout.Series) -> np.ndarray:
        return self.columns[series.column][:, series.index] * series.scale

    def has(self, series: layout.Series) -> bool:
        return bool(len(self.time)) and bool(np.isfinite(self.values(series)).any())


def run_data(runs: Sequence[Run], style: FigureStyle = FigureStyle()) -> list[RunData]:
    out = []
    for i, run in enumerate(runs):
        cols = layout.all_columns(run.timeseries)
        keep = np.ones(run.timeseries.rows, bool) if style.t_min_s is None else run.timeseries.time >= style.t_min_s
        step = max(1, math.ceil(int(keep.sum()) / style.max_points))
        idx = np.flatnonzero(keep)[::step]
        out.append(RunData(run.label, RUN_COLOURS[i % len(RUN_COLOURS)], run.timeseries.time[idx],
                           {k: v[idx] for k, v in cols.items()}))
    return out


def reference_run(data: Sequence[RunData]) -> RunData:
    """Whose desired signal is drawn: the runs share the reference, so the first of those that cover the
    longest time (a run cut short by a safe stop would cut the reference short too)."""
    spans = [d.time[-1] if len(d.time) else -math.inf for d in data]
    return data[spans.index(max(spans))]


def _truth_colour(colour: str) -> tuple[float, float, float]:
    # Grey, tinted towards the run's colour so that two runs' true f can still be told apart.
    return tuple(0.7 * g + 0.3 * c for g, c in zip(_GREY, to_rgb(colour)))  # type: ignore[return-value]


def _line_style(style: str, run: RunData | None) -> dict:
    """How a Series.style is drawn; run None is the desired signal, drawn once."""
    if run is None:
        # On top and dashed: the actual lines usually lie within a line width of it.
        return {"color": DESIRED_COLOUR, "ls": "--", "lw": 1.3, "zorder": 4}
    if style == "truth":
        # Thin and under the estimate; solid, since f chatters and dashes would only add noise.
        return {"color": _truth_colour(run.colour), "ls": "-", "lw": 0.5, "alpha": 0.8, "zorder": 1}
    return {"color": run.colour, "ls": "-", "lw": 1.6 if style == "estimate" else 1.2, "zorder": 3}


def _legend_text(series: layout.Series, run: RunData | None, several_styles: bool) -> str:
    if run is None:
        return "desired"
    if not several_styles:
        return run.label
    return f"{series.label.split()[0]} ({series.style}), {run.label}"


def _pretty_unit(unit: str) -> str:
    return "µs" if unit == "us" else unit.replace("^2", "²")


def _new_figure(width_in: float, height_in: float, style: FigureStyle, constrained: bool = True) -> MplFigure:
    fig = MplFigure(figsize=(width_in, height_in), dpi=style.dpi, layout="constrained" if constrained else None)
    FigureCanvasAgg(fig)
    return fig


# The time figures' grid in inches, fixed: their panels are all alike (a title, time along
# the bottom, a unit up the side), so the space each needs is known without measuring
# every label, which is what the constrained layout spent half of a figure's time on.
MARGIN_IN = {"left": 0.85, "right": 0.2, "top": 0.62, "bottom": 0.55, "row_gap": 0.85, "column_gap": 0.95,
             "legend_row": 0.24}


def _fixed_grid(fig: MplFigure, nrows: int, ncols: int, legend_rows: int) -> None:
    width, height = fig.get_figwidth(), fig.get_figheight()
    m = MARGIN_IN
    bottom = m["bottom"] + legend_rows * m["legend_row"]
    axes_w = (width - m["left"] - m["right"] - (ncols - 1) * m["column_gap"]) / ncols
    axes_h = (height - m["top"] - bottom - (nrows - 1) * m["row_gap"]) / nrows
    fig.subplots_adjust(left=m["left"] / width, right=1 - m["right"] / width, top=1 - m["top"] / height,
                        bottom=bottom / height, wspace=m["column_gap"] / axes_w, hspace=m["row_gap"] / axes_h)


def _no_data(ax) -> None:
    text = getattr(ax, "text2D", ax.text)  # a 3D axes' text() wants a z
    text(0.5, 0.5, NO_DATA, transform=ax.transAxes, ha="center", va="center", color="0.4", fontsize="large")
    if ax.name == "3d":
        ax.set_axis_off()  # bare 3D panes and labels would only float around the message
        return
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_panel(ax, panel: layout.Panel, data: Sequence[RunData], ref: RunData, several_styles: bool,
                style: FigureStyle) -> dict[str, object]:
    """The panel's lines; returns legend text -> line, for the figure's one legend."""
    entries: dict[str, object] = {}
    for series in panel.series:
        if series.style == "desired":
            owners: Sequence[RunData | None] = [None] if ref.has(series) else []
        else:
            owners = [d for d in data if d.has(series)]
        for run in owners:
            src = ref if run is None else run
            owner = "" if run is None else f" — {run.label}"
            (line,) = ax.plot(src.time, src.values(series), label=f"{series.label}{owner}",
                              **_line_style(series.style, run))
            entries.setdefault(_legend_text(series, run, several_styles), line)
    ax.set_title(panel.title, fontsize=style.font_size + 1)
    ax.set_ylabel(_pretty_unit(panel.unit))
    ax.set_xlabel("time (s)")
    if not entries:
        _no_data(ax)
    else:
        ax.grid(True, lw=0.4, alpha=0.5)
        if all(s.style == "error" for s in panel.series):
            _steady_inset(ax, panel, data, style)
    return entries


def _steady_inset(ax, panel: layout.Panel, data: Sequence[RunData], style: FigureStyle) -> None:
    """The error after the transient, zoomed: the start's offset sets the panel's scale, and
    the steady error the paper compares would be a flat line under it."""
    after = style.steady_after_s
    pieces = [(run, run.time >= after) for run in data]
    if not any(m.sum() > 1 for _, m in pieces) or max(run.time[-1] for run in data if len(run.time)) < 2 * after:
        return
    inset = ax.inset_axes([0.40, 0.45, 0.57, 0.48])
    for series in panel.series:
        for run, m in pieces:
            if m.sum() > 1 and run.has(series):
                inset.plot(run.time[m], run.values(series)[m], **_line_style(series.style, run))
    inset.set_title(f"after {after:g} s", fontsize=style.font_size - 2, pad=2)
    inset.tick_params(labelsize=style.font_size - 3)
    inset.grid(True, lw=0.3, alpha=0.5)


def _legend(fig: MplFigure, entries: dict[str, object], style: FigureStyle, fixed: bool = False) -> int:
    """One legend under the panels (above them it would collide with the suptitle), as many
    entries a row as the figure's width holds; the rows it takes. fixed: at the figure's
    bottom edge, for a grid that leaves it room (_fixed_grid)."""
    if not entries:
        return 0
    char_in = 0.52 * style.font_size / 72  # DejaVu Sans' mean advance
    entry_in = max(len(k) for k in entries) * char_in + 0.75  # text, plus the line sample and the gaps
    ncols = max(1, min(len(entries), int(fig.get_figwidth() / entry_in)))
    where = {"loc": "lower center", "bbox_to_anchor": (0.5, 0.0)} if fixed else {"loc": "outside lower center"}
    fig.legend(list(entries.values()), list(entries.keys()), ncols=ncols, frameon=False, **where)
    return math.ceil(len(entries) / ncols)


def time_figure(spec: layout.Figure, data: Sequence[RunData], style: FigureStyle = FigureStyle()) -> MplFigure:
    """One layout Figure, every run (see run_data) overlaid; its axes in the order of spec.panels."""
    ncols = max(1, min(spec.columns, len(spec.panels)))
    nrows = math.ceil(len(spec.panels) / ncols)
    with _rc(style):
        fig = _new_figure(ncols * style.panel_width_in, nrows * style.panel_height_in + style.header_in, style,
                          constrained=False)
        axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
        for ax in axes[len(spec.panels):]:
            ax.remove()
        ref = reference_run(data)
        several = len({s.style for p in spec.panels for s in p.series if s.style != "desired"}) > 1
        entries: dict[str, object] = {}
        spans = [(d.time[0], d.time[-1]) for d in data if len(d.time)]
        for ax, panel in zip(axes, spec.panels):
            for k, v in _draw_panel(ax, panel, data, ref, several, style).items():
                entries.setdefault(k, v)
            lo, hi = (min(a for a, _ in spans), max(b for _, b in spans)) if spans else (0.0, 0.0)
            if ax.lines and hi > lo:  # a run of one tick has no span to set
                ax.set_xlim(lo, hi)
        fig.suptitle(spec.title, fontsize=style.font_size + 3, fontweight="bold", y=1 - 0.08 / fig.get_figheight(),
                     va="top")
        _fixed_grid(fig, nrows, ncols, _legend(fig, entries, style, fixed=True))
    return fig


def _unit_of(column: str, index: int) -> str:
    """A path's axis unit, from the time figure that plots the same element."""
    for spec in layout.FIGURES:
        for panel in spec.panels:
            if any(s.column == column and s.index == index and s.scale == 1.0 for s in panel.series):
                return _pretty_unit(panel.unit)
    return ""


def _axis_names(column: str) -> tuple[str, ...]:
    return {"P_e": layout.EE_AXES, "pose": layout.PLATFORM_AXES}.get(column, layout.ELEMENTS[column])


def _path_lines(ax, key: str, data: Sequence[RunData], ref: RunData, entries: dict[str, object]) -> bool:
    desired, actual, elems = layout.PATHS[key]
    idx = range(elems.start, elems.stop)
    drawn = False
    for run, column in [(None, desired)] + [(d, actual) for d in data]:
        src = ref if run is None else run
        xyz = [src.columns[column][:, i] for i in idx]
        if not len(src.time) or not all(np.isfinite(c).any() for c in xyz):
            continue
        label = "desired" if run is None else f"{actual} — {run.label}"
        (line,) = ax.plot(*xyz, label=label, **_line_style("actual", run))
        entries.setdefault("desired" if run is None else run.label, line)
        if run is None:
            # Where the path starts, so its direction can be read.
            (start,) = ax.plot(*[c[:1] for c in xyz], "o", color=DESIRED_COLOUR, ms=5, zorder=5, label="start")
            entries.setdefault("start", start)
        drawn = True
    names = _axis_names(actual)
    pad = 12 if hasattr(ax, "set_zlabel") else 4  # 3D tick labels sit on the axis labels otherwise
    for i, setter in zip(idx, (ax.set_xlabel, ax.set_ylabel, getattr(ax, "set_zlabel", None))):
        if setter is not None:
            setter(f"{names[i]} ({_unit_of(actual, i)})", labelpad=pad)
    return drawn


def path_figure(data: Sequence[RunData], style: FigureStyle = FigureStyle()) -> MplFigure:
    """Fig. 8: the end effector's path in 3D (left), the platform's in the plane (right)."""
    ref = reference_run(data)
    entries: dict[str, object] = {}
    with _rc(style):
        fig = _new_figure(2 * style.panel_width_in + 1.0, 2.2 * style.panel_height_in + style.header_in, style)
        grid = fig.add_gridspec(1, 2, width_ratios=(1.15, 1))
        ax3 = fig.add_subplot(grid[0], projection="3d")
        if _path_lines(ax3, "ee", data, ref, entries):
            ax3.locator_params(nbins=5)
            ax3.set_box_aspect(None, zoom=0.9)  # room for the z label inside the constrained layout
        else:
            _no_data(ax3)
        # Each axis scaled to its own range (not equal): the deviations are millimetres on metres of path.
        ax3.set_title("end-effector path (axes to their own scales)", fontsize=style.font_size + 1)
        ax2 = fig.add_subplot(grid[1])
        if _path_lines(ax2, "platform", data, ref, entries):
            ax2.grid(True, lw=0.4, alpha=0.5)
        else:
            _no_data(ax2)
        ax2.set_title("platform path (axes to their own scales)", fontsize=style.font_size + 1)
        fig.suptitle(layout.PATH_FIGURE[1], fontsize=style.font_size + 3, fontweight="bold")
        _legend(fig, entries, style)
    return fig


def _rc(style: FigureStyle):
    """The report's font sizes for the figures built inside, leaving the global rcParams as they were."""
    return matplotlib.rc_context({"font.size": style.font_size, "legend.fontsize": style.font_size})


def figure_order() -> list[tuple[str, str]]:
    """(file stem, title) of every figure, in the paper's order: Fig. 8 between 7 and 9, extras last."""
    order = [(f.name, f.title) for f in layout.FIGURES]
    stem = layout.PATH_FIGURE[0]
    at = next((i for i, (n, _) in enumerate(order) if n.startswith("fig") and n > stem), None)
    if at is None:
        at = next((i for i, (n, _) in enumerate(order) if not n.startswith("fig")), len(order))
    return order[:at] + [layout.PATH_FIGURE] + order[at:]


def write_figures(runs: Sequence[Run], out: Path, style: FigureStyle = FigureStyle(),
                  processes: int | None = None) -> list[Path]:
    """One PNG per figure in out, in figure_order(); returns their paths.

    Each figure is matplotlib's Python from start to end (0.3-2 s of it here, most in the
    layout and the text) and shares nothing with the others, so where this process may use
    two CPUs a second process draws every other figure (spawned: it imports matplotlib
    while this one draws). `processes` 1 draws them all here."""
    data = run_data(runs, style)
    stems = [stem for stem, _ in figure_order()]
    if (processes or spare_cpus()) < 2:
        _draw_into(data, stems, out, style)
    else:
        try:
            run_beside(_draw_into, (data, stems[1::2], out, style), lambda: _draw_into(data, stems[0::2], out, style))
        except BesideError as e:
            raise ReportError(f"{out}: drawing the figures failed: {e}") from None
    return [out / f"{stem}.png" for stem in stems]


def _draw_into(data: Sequence[RunData], stems: Sequence[str], out: Path, style: FigureStyle) -> None:
    specs = {f.name: f for f in layout.FIGURES}
    for stem in stems:
        fig = path_figure(data, style) if stem == layout.PATH_FIGURE[0] else time_figure(specs[stem], data, style)
        if fig.get_layout_engine() is not None:
            # savefig lays a constrained figure out twice (in a draw that renders nothing,
            # then in the real one): once is enough
            fig.draw_without_rendering()
            fig.set_layout_engine("none")
        fig.savefig(out / f"{stem}.png", dpi=style.dpi)
