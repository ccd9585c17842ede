"""mobets sweep end to end: every run into its folder, the table, resuming, and the same
metrics as the command a user would have typed for each run."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from mobets.campaign.engines import EngineError, LocalEngine, make_engine
from mobets.campaign.runs import CAMPAIGN_RUN_FILE, run_one
from mobets.campaign.spec import load_campaign
from mobets.campaign.sweep import sweep
from mobets.campaign.table import read_table

MOBETS = Path(sys.executable).parent / "mobets"

CAMPAIGN = """
[campaign]
name = "small"
duration_s = 2.0  # past convergence and a second more: a steady error to report
[axes]
controller = ["eso-nftsm", "nftsm"]
"controller.boundary_layer" = [0.005, 0.02]
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    path = root / "small.toml"
    path.write_text(CAMPAIGN)
    campaign = load_campaign(path)
    result = sweep(campaign, root / "out", LocalEngine(2), progress=False)
    return campaign, result, root / "out"


def test_every_run_has_its_folder_and_its_row(swept):
    campaign, result, out = swept
    assert result.runs == result.ran == 4 and result.resumed == 0 and result.not_done == ()
    rows = read_table(result.table)
    assert [r["run"] for r in rows] == [s.run_id for s in campaign.runs]  # the campaign's order, whatever finished first
    for spec, r in zip(campaign.runs, rows):
        metrics = json.loads((out / "runs" / spec.run_id / "metrics.json").read_text())
        assert r["status"] == "done" and r["controller"] == spec.controller
        assert metrics["controller"] == spec.controller and metrics["duration_s"] == 2.0
        assert float(r["ee_rms_mm"]) == pytest.approx(metrics["tracking"]["ee_rms_mm"], rel=1e-5)
        assert float(r["chattering_1"]) == pytest.approx(metrics["control"]["chattering"][2], rel=1e-5)
    # the axis is in the table as its labels; the runs differ by what they set
    assert {(r["controller"], r["controller.boundary_layer"]) for r in rows} == {
        (c, b) for c in ("eso-nftsm", "nftsm") for b in ("0.005", "0.02")}
    assert len({r["chattering_1"] for r in rows}) == 4
    assert rows[0]["eso_error"] != "" and rows[-1]["eso_error"] == ""  # NFTSM has no observer


def test_a_run_is_what_the_command_line_gives(swept, tmp_path):
    campaign, _, out = swept
    spec = campaign.runs[-1]  # nftsm, boundary layer 0.02
    r = subprocess.run([str(MOBETS), "simulate", "--viewer", "none", "--controller", spec.controller, "--duration", "2",
                        "--out", str(tmp_path / "cli"), *[a for o in spec.overrides for a in ("--set", o)]],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    by_hand = json.loads((tmp_path / "cli" / "metrics.json").read_text())
    in_campaign = json.loads((out / "runs" / spec.run_id / "metrics.json").read_text())
    assert in_campaign["tracking"] == by_hand["tracking"] and in_campaign["control"] == by_hand["control"]


def test_a_second_sweep_runs_only_what_is_not_there(swept):
    campaign, _, out = swept
    again = sweep(campaign, out, LocalEngine(2), progress=False)
    assert again.resumed == 4 and again.ran == 0
    gone = campaign.runs[1]
    (out / "runs" / gone.run_id / "metrics.json").unlink()
    before = {s.run_id: (out / "runs" / s.run_id / CAMPAIGN_RUN_FILE).stat().st_mtime_ns for s in campaign.runs}
    third = sweep(campaign, out, LocalEngine(2), progress=False)
    assert third.resumed == 3 and third.ran == 1
    after = {s.run_id: (out / "runs" / s.run_id / CAMPAIGN_RUN_FILE).stat().st_mtime_ns for s in campaign.runs}
    assert [k for k in before if before[k] != after[k]] == [gone.run_id]
    assert len(read_table(third.table)) == 4


def test_a_changed_run_is_not_taken_for_the_one_in_its_folder(swept):
    campaign, _, out = swept
    changed = replace(campaign.runs[0], duration_s=1.5)  # same folder, another run
    from mobets.campaign.runs import finished_row
    assert finished_row(out, campaign.runs[0]) is not None and finished_row(out, changed) is None


def test_a_run_that_cannot_run_is_a_row_that_says_why_and_runs_again(tmp_path, swept):
    campaign, _, _ = swept
    spec = replace(campaign.runs[0], scenario=str(tmp_path / "deleted.toml"))
    r = run_one(spec, str(tmp_path))
    assert r["status"].startswith("bad input:") and "deleted.toml" in r["status"] and r["ee_rms_mm"] is None
    assert not (tmp_path / "runs" / spec.run_id / CAMPAIGN_RUN_FILE).exists()


def test_the_cli_sweeps_and_says_what_it_did(tmp_path):
    path = tmp_path / "one.toml"
    path.write_text('[campaign]\nduration_s = 0.5\n[axes]\ncontroller = ["nftsm"]\n')
    r = subprocess.run([str(MOBETS), "sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "1 run, 0 already there, 0 not done" in r.stdout and (tmp_path / "out" / "campaign.csv").is_file()
    assert (tmp_path / "out" / "campaign.toml").read_text() == path.read_text()
    again = subprocess.run([str(MOBETS), "sweep", str(tmp_path / "out" / "campaign.toml"), "--out", str(tmp_path / "out")],
                           capture_output=True, text=True, timeout=300)  # resumed from the copy it keeps
    assert again.returncode == 0 and "0 run, 1 already there" in again.stdout, again.stderr


@pytest.mark.parametrize("args, says", [
    (["--engine", "local", "--address", "auto"], "--address is for --engine ray"),
    (["--workers", "0"], "--workers"),
])
def test_bad_engine_options_are_one_line_and_exit_2(tmp_path, args, says):
    path = tmp_path / "one.toml"
    path.write_text('[axes]\ncontroller = ["nftsm"]\n')
    r = subprocess.run([str(MOBETS), "sweep", str(path), "--out", str(tmp_path / "out"), *args],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr


def test_ray_missing_says_which_extra_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the cluster extra were not installed
    with pytest.raises(EngineError, match=r"pip install 'mobets\[cluster\]'"):
        make_engine("ray", None, 1)


def test_a_campaign_report_draws_each_axis_and_the_heat_map_of_two(swept, tmp_path):
    from mobets.report import run_report
    from mobets.report.campaign import load_campaign_table

    _, result, out = swept
    written = run_report([out], tmp_path / "report")
    names = sorted(p.name for p in written)
    assert names == ["against-controller.boundary_layer.png", "against-controller.png",
                     "heat-controller-controller.boundary_layer.png", "report.md"]
    assert all(p.stat().st_size > 10_000 for p in written if p.suffix == ".png")
    md = (tmp_path / "report" / "report.md").read_text()
    table = load_campaign_table(out)
    for r in read_table(result.table):  # each run's row, its steady error as the table has it
        assert f"| {r['controller']} | {r['controller.boundary_layer']} |" in md
        if r["converged"] == "True":  # a second after convergence, within the 2 s
            assert r["steady_rms_mm"] != "" and f"{table.value(r, 'steady_rms_mm'):.3g}" in md


def test_a_campaign_is_reported_alone(swept, tmp_path):
    from mobets.report import ReportError, run_report

    _, _, out = swept
    with pytest.raises(ReportError, match="a campaign is reported alone"):
        run_report([out, out / "runs" / "x"], tmp_path / "r")


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("signum", ["SIGTERM", "SIGKILL"])
def test_a_sweep_stopped_mid_campaign_leaves_no_worker_and_its_table(tmp_path, signum):
    """SIGTERM is Ctrl-C (exit 130, the table of what finished); after a SIGKILL the
    workers die with it (before: idle pool workers stayed for ever, parented to init)."""
    import signal
    import time

    path = tmp_path / "long.toml"
    path.write_text('[campaign]\nduration_s = 4.0\n[axes]\n"eso.w0" = [4.0, 5.0, 6.0, 7.0, 8.0, 9.0]\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([str(MOBETS), "sweep", str(path), "--out", str(out), "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not (out / "campaign.csv").is_file() and time.monotonic() < deadline:
        time.sleep(0.2)  # the first run done: the pool is up and busy with the next
    assert (out / "campaign.csv").is_file(), proc.communicate(timeout=60)
    workers = _children(proc.pid)
    assert workers
    proc.send_signal(getattr(signal, signum))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == (130 if signum == "SIGTERM" else -signal.SIGKILL), stderr
    if signum == "SIGTERM":
        assert "interrupted" in stderr and "Traceback" not in stderr
    gone_by = time.monotonic() + 30
    while any(_alive(w) for w in workers) and time.monotonic() < gone_by:
        time.sleep(0.2)
    assert not [w for w in workers if _alive(w)], "a pool worker outlived its sweep"
    rows = read_table(out / "campaign.csv")
    assert 1 <= len(rows) < 6 and all(r["status"] == "done" for r in rows)
