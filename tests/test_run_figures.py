"""Every run leaves its figures (mobets/report/run_figures.py): the paper's, as PNG, and
report.md in DIR/figures/, once the run's files are written; MOBETS_FIGURES=0 or
--no-figures skips them, and a drawing that fails never costs the run its files or its
exit code. (The real-time run drawn with its lock-step twin overlaid is in
tests/test_lockstep_twin.py.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from mobets import log
from mobets.report.beside import BesideError, run_beside
from mobets.report.figures import figure_order, write_figures
from mobets.report.run_figures import Figures, draw_run_figures
from mobets.report.runs import load_runs
from run_rig import MOBETS, _assert_no_traceback, _run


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
    assert draw_run_figures(tmp_path) == Figures(None)
    said = capsys.readouterr().err.strip().splitlines()
    assert said[0] == "mobets: drawing the run's figures (Ctrl-C skips them; --no-figures does next time)"
    assert len(said) == 2 and said[1].startswith(f"mobets: warning: figures: {tmp_path}: no timeseries.csv"), said
    assert said[1].endswith(f"`mobets report {tmp_path} --out {tmp_path / 'figures'}` draws them from the run's files")
    assert (tmp_path / "metrics.json").is_file()


def test_two_processes_draw_the_same_figures_as_one(tmp_path):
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


def test_the_second_process_says_why_it_failed_or_that_it_died(tmp_path):
    with pytest.raises(BesideError, match=r"^FileNotFoundError: .*missing"):
        run_beside(Path.read_text, (tmp_path / "missing",), lambda: None)
    with pytest.raises(BesideError, match=r"^the second process ended without finishing its part \(exit 3\)$"):
        run_beside(os._exit, (3,), lambda: None)
    here = []
    run_beside(Path.write_text, (tmp_path / "theirs", "drawn"), lambda: here.append("mine"))
    assert (tmp_path / "theirs").read_text() == "drawn" and here == ["mine"]


def test_a_ctrl_c_while_the_figures_draw_skips_them_and_keeps_the_runs_outcome(tmp_path):
    """As a terminal's Ctrl-C: SIGINT to the whole process group, the drawing process too,
    once the run's files are written and the drawing has begun."""
    out = tmp_path / "run"
    proc = subprocess.Popen([str(MOBETS), "simulate", "--duration", "0.3", "--viewer", "none", "--figures",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    said = []
    for line in proc.stderr:
        said.append(line)
        if "drawing the run's figures" in line:
            time.sleep(0.5)  # into the drawing: the second process spawned and importing
            os.killpg(proc.pid, signal.SIGINT)
            break
    rest, err = proc.communicate(timeout=60)
    err = "".join(said) + err
    assert proc.returncode == 0, err  # the run completed; only its pictures were cut short
    _assert_no_traceback(err)
    assert f"figures: interrupted; `mobets report {out} --out {out / 'figures'}` draws them" in err, err
    assert json.loads((out / "metrics.json").read_text())["exit"] == "completed"
    assert (out / "run.rrd").is_file()  # the recording closed after it
    deadline = time.monotonic() + 10.0  # multiprocessing's resource tracker goes once its parent has
    while (left := _living_in_group(proc.pid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, f"outlived the run: {left}"


def _living_in_group(pgid: int) -> list[str]:
    """The processes of process group pgid that have not exited (a zombie has: only its
    parent's wait is missing)."""
    living = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        name, fields = text[text.index("(") + 1:text.rindex(")")], text[text.rindex(")") + 2:].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            living.append(name)
    return living
