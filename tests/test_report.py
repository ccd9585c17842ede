"""`mobets report`: the figures drawn from the layout tables, the metrics table, the errors."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mobets.outputs import METRICS_FILE, TIMESERIES_FILE
from mobets.report import ReportError, run_report
from mobets.report.runs import load_run, load_runs, run_labels
from mobets.report.table import MISSING, Row, format_cell, markdown_table, metrics_csv
from mobets.simulate_command import run_simulate
from mobets.telemetry.layout import FIGURES, PATH_FIGURE

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dirs(tmp_path_factory, cfg, scenario) -> dict[str, Path]:
    """Two short closed-loop runs, as `mobets simulate --duration 0.5` writes them."""
    root = tmp_path_factory.mktemp("runs")
    dirs = {}
    for controller in ("nftsm", "eso-nftsm"):
        dirs[controller] = root / controller
        assert run_simulate(cfg, scenario, controller, 0.5, None, dirs[controller], Path("mobets.toml"),
                            figures=False) == 0
    return dirs


@pytest.fixture(scope="module")
def report(run_dirs, tmp_path_factory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("report") / "out"  # not there yet: run_report creates it
    return out, run_report([run_dirs["nftsm"], run_dirs["eso-nftsm"]], out)


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def metrics_of(path: Path) -> dict:
    return json.loads((path / METRICS_FILE).read_text())


# --- 1. the files ----------------------------------------------------------------------------


def test_report_writes_one_png_per_figure_and_the_tables(report):
    out, written = report
    expected = [f"{f.name}.png" for f in FIGURES] + [f"{PATH_FIGURE[0]}.png"]
    names = [p.name for p in written]
    assert sorted(names) == sorted(expected + ["report.md", "metrics.csv"])
    assert all(p.parent == out and p.is_file() for p in written)
    for p in written:
        if p.suffix == ".png":
            width, height = png_size(p)
            # Readable at 100 %: several hundred pixels each way, not a poster.
            assert 600 <= width <= 2500 and 400 <= height <= 2500, (p.name, width, height)


def test_pngs_decode_to_images_with_content(report):
    from matplotlib.image import imread

    out, _ = report
    img = imread(out / "fig04_cartesian_tracking.png")
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert png_size(out / "fig04_cartesian_tracking.png") == (img.shape[1], img.shape[0])
    assert img[..., :3].std() > 0.05, "an empty canvas"


def table_row(md: str, title: str) -> list[str]:
    (line,) = [ln for ln in md.splitlines() if ln.startswith(f"| {title} |")]
    return [c.strip() for c in line.strip("|").split("|")][1:]


def test_report_md_compares_the_controllers(report, run_dirs):
    out, _ = report
    md = (out / "report.md").read_text()
    assert "| metric | NFTSM (simulate) | ESO-NFTSM (simulate) |" in md
    ee = [metrics_of(run_dirs[c])["tracking"]["ee_rms_mm"] for c in ("nftsm", "eso-nftsm")]
    assert table_row(md, "end-effector RMS error (mm)") == [f"{v:.3f}" for v in ee]
    # NFTSM has no observer: its ESO cell is missing, the ESO-NFTSM one is a number.
    nftsm_eso, eso_eso = table_row(md, "ESO disturbance error RMS(x3_hat - f)/RMS(f) (ratio)")
    assert nftsm_eso == MISSING and float(eso_eso) > 0
    # simulate has no loop or bus: those sections are left out rather than filled with dashes.
    assert "Loop (mobets run)" not in md and "transactions" not in md
    # Every figure is embedded by a relative path that resolves, under its title.
    for f in FIGURES:
        assert f"### {f.title}\n\n![{f.title}]({f.name}.png)" in md
        assert (out / f"{f.name}.png").is_file()
    assert f"]({PATH_FIGURE[0]}.png)" in md


def test_metrics_csv_has_one_scalar_a_line(report, run_dirs):
    out, _ = report
    lines = (out / "metrics.csv").read_text().splitlines()
    assert lines[0] == "section,metric,unit,NFTSM (simulate),ESO-NFTSM (simulate)"
    torque = metrics_of(run_dirs["eso-nftsm"])["control"]["torque_rms"]
    (row,) = [ln for ln in lines if ln.startswith("Control,torque RMS 2,")]
    assert float(row.split(",")[-1]) == pytest.approx(torque[3])
    (eso,) = [ln for ln in lines if ",ESO disturbance error" in ln]
    assert eso.split(",")[3] == ""  # missing: empty, not a dash, for tools


# --- 2. the overlay ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def plotted(run_dirs):
    from mobets.report.figures import run_data

    runs = load_runs([run_dirs["nftsm"], run_dirs["eso-nftsm"]])
    return runs, run_data(runs)


def spec(name: str):
    return next(f for f in FIGURES if f.name == name)


def test_tracking_panel_has_the_desired_once_and_one_actual_per_run(plotted):
    from mobets.report.figures import DESIRED_COLOUR, time_figure

    runs, data = plotted
    fig = time_figure(spec("fig04_cartesian_tracking"), data)
    ax = fig.axes[0]
    assert ax.get_title() == "end effector X"
    assert ax.get_ylabel() == "m" and ax.get_xlabel() == "time (s)"
    labels = [ln.get_label() for ln in ax.lines]
    assert labels == ["X desired", "X actual — NFTSM (simulate)", "X actual — ESO-NFTSM (simulate)"]
    desired, *actual = ax.lines
    assert desired.get_color() == DESIRED_COLOUR and desired.get_linestyle() == "--"
    for line, run in zip(actual, runs):
        np.testing.assert_array_equal(line.get_ydata(), run.timeseries["P_e"][:, 0])
    np.testing.assert_array_equal(desired.get_ydata(), runs[0].timeseries["P_d"][:, 0])
    assert actual[0].get_color() != actual[1].get_color()
    assert fig.get_suptitle() == spec("fig04_cartesian_tracking").title
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["desired", "NFTSM (simulate)", "ESO-NFTSM (simulate)"]


def test_a_run_keeps_its_colour_across_figures(plotted):
    from mobets.report.figures import time_figure

    _, data = plotted
    tracking = time_figure(spec("fig04_cartesian_tracking"), data).axes[0].lines[1:]
    torques = time_figure(spec("fig11_torques"), data).axes[0].lines
    assert [ln.get_color() for ln in tracking] == [ln.get_color() for ln in torques]


def test_eso_panel_draws_an_estimate_only_where_there_is_one(plotted):
    from mobets.report.figures import time_figure

    _, data = plotted
    ax = time_figure(spec("extra_eso_disturbance"), data).axes[2]
    labels = [ln.get_label() for ln in ax.lines]
    # NFTSM's x3_hat is all NaN: no line for it; the true f of both runs, thinner.
    assert labels == ["x3_hat joint 1 — ESO-NFTSM (simulate)", "f joint 1 — NFTSM (simulate)",
                      "f joint 1 — ESO-NFTSM (simulate)"]
    estimate, *truth = ax.lines
    assert all(t.get_linewidth() < estimate.get_linewidth() for t in truth)


def test_panels_without_data_say_so(plotted):
    from mobets.report.figures import NO_DATA, time_figure

    _, data = plotted
    fig = time_figure(spec("extra_loop_health"), data)  # simulate leaves the loop columns NaN
    assert len(fig.axes) == len(spec("extra_loop_health").panels) == 4
    for ax in fig.axes:
        assert not ax.lines
        assert [t.get_text() for t in ax.texts] == [NO_DATA]
    assert not fig.legends


def test_path_figure_has_a_3d_and_a_2d_axes(plotted):
    from mobets.report.figures import path_figure

    runs, data = plotted
    fig = path_figure(data)
    ax3, ax2 = fig.axes
    assert ax3.name == "3d" and ax2.name == "rectilinear"
    assert (ax3.get_xlabel(), ax3.get_ylabel(), ax3.get_zlabel()) == ("X (m)", "Y (m)", "Z (m)")
    assert (ax2.get_xlabel(), ax2.get_ylabel()) == ("x_v (m)", "y_v (m)")
    paths = [ln for ln in ax2.lines if ln.get_marker() in ("None", "", None)]
    assert len(paths) == 1 + len(runs)
    np.testing.assert_array_equal(paths[2].get_xdata(), runs[1].timeseries["pose"][:, 0])


def test_the_approach_of_mobets_run_is_left_out(plotted):
    from mobets.report.figures import run_data

    runs, _ = plotted
    ts = runs[0].timeseries
    shifted = replace(ts, t=ts.t - 0.2)  # as if the first 0.2 s drove the arm to the path's start
    (data,) = run_data([replace(runs[0], timeseries=shifted)])
    assert data.time[0] >= 0 and len(data.time) == int((shifted.time >= 0).sum())


def test_a_run_stopped_before_the_path_draws_nothing_and_takes_nothing_from_the_reference(plotted):
    from mobets.report.figures import NO_DATA, path_figure, run_data, time_figure

    runs, _ = plotted
    ts = runs[0].timeseries
    approach_only = replace(runs[0], timeseries=replace(ts, t=ts.t - 10.0), label="stopped")  # safe stop at t < 0
    data = run_data([approach_only, runs[1]])
    assert len(data[0].time) == 0
    ax = time_figure(spec("fig04_cartesian_tracking"), data).axes[0]
    # The desired signal comes from the run that has one, though it is not the first.
    assert [ln.get_label() for ln in ax.lines] == ["X desired", "X actual — ESO-NFTSM (simulate)"]
    alone = run_data([approach_only])
    assert all(t.get_text() == NO_DATA for a in path_figure(alone).axes for t in a.texts)
    assert all(not a.lines for a in time_figure(spec("fig10_joint_errors"), alone).axes)


# --- 3. bad directories -----------------------------------------------------------------------


def bad_dir(kind: str, good: Path, root: Path) -> Path:
    d = root / kind
    if kind == "missing":
        return d
    if kind == "a_file":
        d.write_text("x")
        return d
    d.mkdir()
    if kind == "empty":
        return d
    shutil.copy(good / METRICS_FILE, d / METRICS_FILE)
    if kind == "no_timeseries":
        return d
    shutil.copy(good / TIMESERIES_FILE, d / TIMESERIES_FILE)
    if kind == "corrupt_json":
        (d / METRICS_FILE).write_text('{"controller": "nftsm", ')
    elif kind == "not_metrics":
        (d / METRICS_FILE).write_text("[1, 2]")
    elif kind == "corrupt_csv":
        lines = (d / TIMESERIES_FILE).read_text().splitlines()
        (d / TIMESERIES_FILE).write_text("\n".join(lines[:5] + [lines[5][: len(lines[5]) // 2]]) + "\n")
    elif kind == "csv_wrong_columns":
        (d / TIMESERIES_FILE).write_text("t,a,b\n0,1,2\n")
    return d


@pytest.mark.parametrize("kind, says", [
    ("missing", "no such directory"), ("a_file", "not a directory"), ("empty", "no metrics.json"),
    ("no_timeseries", "no timeseries.csv"), ("corrupt_json", "not valid JSON"), ("not_metrics", "not the metrics"),
    ("corrupt_csv", "cannot be read as a timeseries"), ("csv_wrong_columns", "missing"),
])
def test_a_bad_directory_is_one_line_naming_it(kind, says, run_dirs, tmp_path):
    d = bad_dir(kind, run_dirs["nftsm"], tmp_path)
    with pytest.raises(ReportError) as err:
        load_run(d)
    message = str(err.value)
    assert str(d) in message and says in message
    assert "\n" not in message


def test_a_bad_directory_stops_the_report_before_it_writes(run_dirs, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(ReportError, match="is this a directory written by mobets simulate or mobets run"):
        run_report([run_dirs["nftsm"], tmp_path], out)
    assert not out.exists()


def test_no_directories_is_an_error(tmp_path):
    with pytest.raises(ReportError, match="no run directory"):
        run_report([], tmp_path / "out")


# --- 4. the table -----------------------------------------------------------------------------

FULL = {
    "controller": "eso-nftsm", "mode": "emulate", "rate_hz": 500.0, "duration_s": 10.0, "exit": "completed",
    "tracking": {"ee_rms_mm": 3.33301, "convergence_time_s": None, "converged": False,
                 "joint_rms_rad": [0.0196, 0.0212, None, 0.00322, 0.00253]},
    "loop": {"achieved_rate_hz": 499.96, "missed": 0, "lateness_us": {"p50": 12.4, "p99": 80.6, "max": 211.0}},
}
BARE = {"controller": "nftsm", "mode": "simulate", "exit": "interrupted", "exit_reason": "interrupted at t = 1.2 s"}


def test_table_marks_missing_values_and_puts_units_in_the_row_names():
    md = markdown_table(["A", "B"], [FULL, BARE])
    assert table_row(md, "end-effector RMS error (mm)") == ["3.333", MISSING]
    assert table_row(md, "convergence time (s)") == ["never", MISSING]  # null: it never converged
    assert table_row(md, "converged") == ["no", MISSING]
    assert table_row(md, "joint RMS error R / L / 1 / 2 / 3 (mrad)") == [f"19.60 / 21.20 / {MISSING} / 3.22 / 2.53",
                                                                         MISSING]
    assert table_row(md, "lateness p50 / p99 / max (µs)") == ["12 / 81 / 211", MISSING]
    assert table_row(md, "missed periods") == ["0", MISSING]
    assert table_row(md, "CPU (%)") == [MISSING, MISSING]
    assert table_row(md, "torque RMS R / L / 1 / 2 / 3 (N m)") == [MISSING, MISSING]
    # The run with a loop section brings the section; the bus section stays out.
    assert "### Loop (mobets run)" in md and "### Servo bus" not in md
    assert "- B: interrupted at t = 1.2 s" in md
    assert "### Against lock-step" not in md and "verdict" not in md


def test_a_run_judged_against_lockstep_brings_the_comparison():
    judged = {**FULL, "loop": {**FULL["loop"], "worst_second": {"from_s": 2.0, "missed": 7, "deadlines": 500}},
              "against_lockstep": {"verdict": "within", "ratio": 1.1094, "lockstep": {"rms_after_mm": 0.1916}}}
    md = markdown_table(["A", "B"], [judged, FULL])
    assert "### Against lock-step (mobets run --against-lockstep)" in md
    assert table_row(md, "verdict") == ["within", MISSING]
    assert table_row(md, "lock-step twin's RMS error after convergence (mm)") == ["0.192", MISSING]
    assert table_row(md, "real time over lock-step (ratio)") == ["1.11", MISSING]
    assert table_row(md, "deadlines missed in the worst second") == ["7", MISSING]


def test_cells_escape_the_markdown_table_and_count_integers():
    assert format_cell({"exit": "a | b"}, Row("exit", "", ("exit",), "s")) == "a | b"
    md = markdown_table(["x|y"], [{**BARE, "exit": "safe_stop", "exit_reason": "p | q"}])
    assert "| metric | x\\|y |" in md
    assert format_cell({"bus": {"retries": 3}}, Row("retries", "", ("bus", "retries"), "d")) == "3"
    assert format_cell({"v": float("nan")}, Row("v", "s", ("v",))) == MISSING


def test_csv_leaves_missing_values_empty():
    lines = metrics_csv(["A", "B"], [FULL, BARE]).splitlines()
    assert "Tracking,joint RMS error 1,mrad,," in lines
    assert "Loop (mobets run),lateness p99,µs,80.6," in lines


# --- labels, imports --------------------------------------------------------------------------


def test_runs_of_one_controller_are_told_apart_by_their_directory(plotted):
    runs, _ = plotted
    a = replace(runs[0], path=Path("runs/first"))
    b = replace(runs[0], path=Path("runs/second"))
    assert run_labels([a, b, runs[1]]) == ["NFTSM (simulate, first)", "NFTSM (simulate, second)",
                                           "ESO-NFTSM (simulate)"]
    assert run_labels([a, a]) == ["NFTSM (simulate, runs/first)", "NFTSM (simulate, runs/first) #2"]


def test_the_table_and_the_loader_do_not_import_matplotlib():
    code = "import sys, mobets.report, mobets.report.table; assert 'matplotlib' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_error_panels_zoom_in_after_the_transient_and_tracking_panels_do_not(plotted):
    from mobets.report.figures import FigureStyle, time_figure

    _, data = plotted
    style = FigureStyle(steady_after_s=0.2)  # the runs here last 0.5 s
    errors = time_figure(spec("fig05_cartesian_errors"), data, style)
    for ax in errors.axes:
        if ax in [c for a in errors.axes for c in a.child_axes]:
            continue
        (inset,) = ax.child_axes
        assert len(inset.lines) == len(data)  # every run, in its colour
        assert [line.get_color() for line in inset.lines] == [line.get_color() for line in ax.lines]
        for line in inset.lines:
            assert line.get_xdata().min() >= 0.2
    tracking = time_figure(spec("fig04_cartesian_tracking"), data, style)
    assert all(not ax.child_axes for ax in tracking.axes)
    short = time_figure(spec("fig05_cartesian_errors"), data, FigureStyle(steady_after_s=1.0))
    assert all(not ax.child_axes for ax in short.axes)  # too short a run to have a steady part


def test_every_time_figure_keeps_its_labels_inside_and_apart(plotted):
    """The fixed grid (report/figures.py MARGIN_IN) leaves each panel room for its title,
    its tick labels and its unit: every panel's extent lies within the figure, no two
    panels' extents overlap, and the legend is clear of them all."""
    from mobets.report.figures import time_figure

    _, data = plotted
    for figure in FIGURES:
        fig = time_figure(figure, data)
        renderer = fig.canvas.get_renderer()
        page = fig.bbox
        panels = [ax.get_tightbbox(renderer) for ax in fig.axes]
        for box in panels:
            assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1, figure.name
        for i, a in enumerate(panels):
            for b in panels[i + 1:]:
                assert not a.overlaps(b), figure.name
        for legend in fig.legends:
            box = legend.get_window_extent(renderer)
            assert page.y0 <= box.y0 and not any(box.overlaps(p) for p in panels), figure.name
        title = fig._suptitle.get_window_extent(renderer)
        assert title.y1 <= page.y1 and not any(title.overlaps(p) for p in panels), figure.name
