"""Every run leaves its figures (mobets/report/run_figures.py): the paper's, as PNG, and
report.md in DIR/figures/, once the run's files are written; MOBETS_FIGURES=0 or
--no-figures skips them, and a drawing that fails never costs the run its files or its
exit code. (The real-time run drawn with its lock-step twin overlaid is in
tests/test_lockstep_twin.py.)"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from mobets import log
from mobets.report.figures import FigureStyle, _draw_beside, figure_order, run_data, write_figures
from mobets.report.run_figures import draw_run_figures
from mobets.report.runs import ReportError, load_runs
from run_rig import _assert_no_traceback, _run


def test_a_simulation_leaves_its_figures_and_the_variable_skips_them(tmp_path):
    assert os.environ["MOBETS_FIGURES"] == "0"  # the suite's default (conftest.py)
    drawn, skipped = tmp_path / "drawn", tmp_path / "skipped"
    r = _run(["simulate", "--duration", "1", "--viewer", "none", "--figures", "--out", drawn], cwd=Path.cwd())
    assert r.returncode == 0, r.stderr
    _assert_no_traceback(r.stderr)
    figures = drawn / "figures"
    assert sorted(p.stem for p in figures.glob("*.png")) == sorted(stem for stem, _ in figure_order())
    assert all(p.stat().st_size > 10_000 for p in figures.glob("*.png"))  # drawn, not empty canvases
    report = (figures / "report.md").read_text()
    assert "**ESO-NFTSM (simulate)**" in report
    assert all(f"]({stem}.png)" in report for stem, _ in figure_order())
    assert f"figures in {figures}/" in r.stderr
    assert json.loads((drawn / "metrics.json").read_text())["exit"] == "completed"

    r = _run(["simulate", "--duration", "0.2", "--viewer", "none", "--out", skipped], cwd=Path.cwd())
    assert r.returncode == 0, r.stderr
    assert (skipped / "metrics.json").is_file() and not (skipped / "figures").exists()


def test_figures_that_cannot_be_drawn_leave_the_run_and_say_how_to_draw_them_later(tmp_path, capsys):
    log.configure()
    (tmp_path / "metrics.json").write_text(json.dumps({"controller": "nftsm", "exit": "safe_stop",
                                                       "exit_reason": "no valid state at activation"}))
    assert draw_run_figures(tmp_path) is None
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mobets: warning: figures: {tmp_path}: no timeseries.csv"), err
    assert err.endswith(f"`mobets report {tmp_path} --out {tmp_path / 'figures'}` draws them from the run's files")
    assert "\n" not in err and (tmp_path / "metrics.json").is_file()


def test_two_processes_draw_the_same_figures_as_one_and_a_failure_in_the_second_is_raised(tmp_path):
    run = tmp_path / "run"
    r = _run(["simulate", "--duration", "0.5", "--viewer", "none", "--out", run], cwd=Path.cwd())
    assert r.returncode == 0, r.stderr
    runs = load_runs([run])
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir(), two.mkdir()
    assert write_figures(runs, one, processes=1) == [one / f"{stem}.png" for stem, _ in figure_order()]
    write_figures(runs, two, processes=2)
    for png in one.glob("*.png"):
        assert (two / png.name).read_bytes() == png.read_bytes(), png.name
    with pytest.raises(ReportError, match=r"drawing the figures failed: FileNotFoundError"):
        _draw_beside(run_data(runs), [], ["fig04_cartesian_tracking"], tmp_path / "missing", FigureStyle())
