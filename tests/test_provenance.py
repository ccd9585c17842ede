"""A run folder holds what it takes to run it again: the resolved configuration and
scenario, and run.json; run from its own config.toml, a run does the same again."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path

MOBETS = Path(sys.executable).parent / "mobets"
ARGS = ("--duration", "0.3", "--rate", "250", "--viewer", "none")


def _simulate(out: Path, *extra: str) -> subprocess.CompletedProcess:
    r = subprocess.run([str(MOBETS), "simulate", *ARGS, "--out", str(out), *extra], capture_output=True, text=True,
                       timeout=300, cwd=out.parent)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def first(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("provenance") / "first"
    _simulate(out, "--set", "eso.w0=30")
    return out


def test_the_folder_holds_the_resolved_configuration_with_the_set_applied(first):
    cfg = load_config(first / "config.toml")
    assert cfg.eso.w0 == 30.0
    shipped = load_config(overrides=("eso.w0=30",))
    assert cfg.model_copy(update={"simulation": shipped.simulation}) == shipped  # all but the scenario's path
    assert cfg.simulation.scenario == "scenario.toml"
    assert load_scenario(first / "scenario.toml") == load_scenario(scenario_path(shipped))


def test_run_json_says_what_ran_where(first):
    run = json.loads((first / "run.json").read_text())
    assert run["command"][1:3] == ["simulate", "--duration"] and "eso.w0=30" in run["command"]
    assert run["mobets_version"] and run["host"]["python"] and run["host"]["cpus"] >= 1
    assert run["git_commit"] is None or re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", run["git_commit"])


def test_a_run_from_its_own_folder_does_the_same_again(first, tmp_path):
    again = tmp_path / "again"
    _simulate(again, "--config", str(first / "config.toml"))
    a, b = (json.loads((d / "metrics.json").read_text()) for d in (first, again))
    assert a["tracking"] == b["tracking"] and a["control"] == b["control"]
