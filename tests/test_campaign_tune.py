"""mobets tune: the objective as documented, a bad [tune] said in one line, and a short
study that resumes and writes a configuration --config takes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from mobets.campaign.spec import load_campaign
from mobets.campaign.tune import TuneSpec, load_tune, objective, run_score
from mobets.core.config import ConfigError, load_config

MOBETS = Path(sys.executable).parent / "mobets"


def row(steady=None, converged=True, rms=1.0, chattering=(0.0, 0.0, 0.0), eso=None, status="done"):
    r = {"run": "r", "status": status, "converged": converged, "steady_rms_mm": steady, "ee_rms_mm": rms,
         "eso_error": eso}
    r.update({f"chattering_{j}": c for j, c in zip("123", chattering)})
    return r


def test_the_objective_is_the_worst_run_plus_the_weighted_means():
    tune = TuneSpec(space=(), chattering_weight_mm=0.1, eso_weight_mm=1.0, not_converged_mm=10.0)
    rows = [row(0.2, chattering=(1.0, 2.0, 3.0), eso=0.1), row(0.5, chattering=(3.0, 3.0, 3.0), eso=0.3)]
    # worst steady 0.5; mean arm chattering (2 + 3) / 2 = 2.5; mean ESO error 0.2
    assert objective(rows, tune) == pytest.approx(0.5 + 0.1 * 2.5 + 1.0 * 0.2)


def test_a_run_that_never_converged_scores_the_penalty_plus_its_rms():
    tune = TuneSpec(space=(), not_converged_mm=10.0)
    assert run_score(row(None, converged=False, rms=3.0), tune) == 13.0
    assert run_score(row(None, converged=True, rms=3.0), tune) == 13.0  # converged too late for a steady window
    assert math.isinf(run_score(row(status="failed: boom", rms=None), tune))
    # so a converged run always beats one that did not, however well the other did on RMS
    assert objective([row(0.9)], tune) < objective([row(None, converged=False, rms=0.1)], tune)


def write(tmp_path, tune_text: str) -> Path:
    path = tmp_path / "t.toml"
    path.write_text('[campaign]\nduration_s = 1.0\ncontroller = "eso-nftsm"\n[axes]\nscenario = ["default"]\n'
                    + tune_text)
    return path


@pytest.mark.parametrize("text, says", [
    ("", "has no [tune] table"),
    ("[tune]\ntrials = 3\n", "give [tune.space]"),
    ('[tune.space]\n"eso.w0" = { low = 5.0 }\n', "give { low = ..., high = ..."),
    ('[tune.space]\n"eso.w0" = { low = 5.0, high = 1.0 }\n', "low < high"),
    ('[tune.space]\n"eso.w0" = { low = 0.0, high = 1.0, log = true }\n', "a log range needs low > 0"),
    ('[tune.space]\n"eso.w0" = { low = -5.0, high = 1.0 }\n', "w0"),  # the configuration refuses the bound
    ('[tune.space]\n"eso.nope" = { low = 1.0, high = 2.0 }\n', "nope"),
    ('[tune]\nbudget = 3\n[tune.space]\n"eso.w0" = { low = 1.0, high = 2.0 }\n', "unknown key(s) ['budget']"),
])
def test_a_bad_tune_table_is_one_line(tmp_path, text, says):
    with pytest.raises(ConfigError) as e:
        load_tune(load_campaign(write(tmp_path, text)))
    assert says in str(e.value)


def test_optuna_missing_says_which_extra_to_install(monkeypatch, tmp_path):
    from mobets.campaign.engines import EngineError, LocalEngine
    from mobets.campaign.tune import tune_campaign

    monkeypatch.setitem(sys.modules, "optuna", None)
    campaign = load_campaign(write(tmp_path, '[tune.space]\n"eso.w0" = { low = 3.0, high = 30.0 }\n'))
    with pytest.raises(EngineError, match=r"pip install 'mobets\[tune\]'"):
        tune_campaign(campaign, load_tune(campaign), tmp_path / "out", LocalEngine(1))


def test_the_shipped_tuning_campaign_reads():
    from mobets.core.config import DEFAULT_CONFIG

    tune = load_tune(load_campaign(DEFAULT_CONFIG.parent / "campaigns" / "tuned.toml"))
    assert {d.key for d in tune.space} >= {"controller.k3", "controller.k4", "eso.w0"} and tune.trials > 0


def test_a_short_study_resumes_and_writes_a_configuration_run_takes(tmp_path):
    pytest.importorskip("optuna")
    path = write(tmp_path, '[tune]\nseed = 3\n[tune.space]\n"eso.w0" = { low = 3.0, high = 30.0, log = true }\n')
    out = tmp_path / "study"
    first = subprocess.run([str(MOBETS), "tune", str(path), "--out", str(out), "--trials", "2", "--workers", "1"],
                           capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    assert "2 trials run (2 in the study)" in first.stdout
    second = subprocess.run([str(MOBETS), "tune", str(path), "--out", str(out), "--trials", "3", "--workers", "1"],
                            capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stderr
    assert "1 trials run (3 in the study)" in second.stdout  # the study went on, it did not start again
    tuned = out / "tuned.toml"
    cfg = load_config(tuned)
    assert 3.0 <= cfg.eso.w0 <= 30.0
    # the best trial's runs are in the study's folder, and the file reproduces the best one's metrics
    import optuna

    study = optuna.load_study(study_name="t", storage=f"sqlite:///{out / 'study.db'}")
    best = study.best_trial
    trial_run = json.loads((out / "runs" / f"trial{best.number:04d}-default" / "metrics.json").read_text())
    again = subprocess.run([str(MOBETS), "simulate", "--viewer", "none", "--config", str(tuned), "--duration", "1",
                            "--out", str(tmp_path / "again")], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    rerun = json.loads((tmp_path / "again" / "metrics.json").read_text())
    assert rerun["tracking"] == trial_run["tracking"]
