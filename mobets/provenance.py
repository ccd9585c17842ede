"""What makes a run reproducible from its folder: the resolved configuration and scenario
(`config.toml`, `scenario.toml`: `--set` applied, every default written out), and
`run.json` (the mobets version, the git commit when run from a checkout, the command line,
the host, and the ports and devices found). `mobets run --config RUN/config.toml` runs it
again: the configuration names its scenario beside it.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import tomli_w

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.loop.cpu import usable_cpus

CONFIG_FILE, SCENARIO_FILE, RUN_FILE = "config.toml", "scenario.toml", "run.json"


def _without_nones(x):
    """TOML has no null: a None is the schema's default, so it is left out."""
    if isinstance(x, dict):
        return {k: _without_nones(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_without_nones(v) for v in x]
    return x


def resolved_toml(model) -> str:
    return tomli_w.dumps(_without_nones(model.model_dump(mode="json")))


def git_commit(folder: Path = Path(__file__).resolve().parent) -> str | None:
    """HEAD of the checkout mobets runs from (with '+dirty' for uncommitted changes), or
    None when it is installed from a wheel."""
    try:
        head = subprocess.run(["git", "-C", str(folder), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return head.stdout.strip() + ("+dirty" if dirty else "")


def write_provenance(out_dir: Path, cfg: MobetsConfig, scenario: ScenarioConfig | None, ports: dict | None) -> None:
    if scenario is not None:
        (out_dir / SCENARIO_FILE).write_text(resolved_toml(scenario))
        cfg = cfg.model_copy(update={"simulation": cfg.simulation.model_copy(update={"scenario": SCENARIO_FILE})})
    (out_dir / CONFIG_FILE).write_text(resolved_toml(cfg))
    try:
        version = metadata.version("mobets")
    except metadata.PackageNotFoundError:
        version = None
    run = {"mobets_version": version, "git_commit": git_commit(), "command": sys.argv,
           "started_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
           "host": {"name": platform.node(), "system": platform.platform(), "python": platform.python_version(),
                    "cpus": usable_cpus()},
           "ports": ports or {}, "devices": None}
    (out_dir / RUN_FILE).write_text(json.dumps(run, indent=2) + "\n")


def add_devices(out_dir: Path, devices: dict | None) -> None:
    """What configure found (metrics.json's `robot`), once the run has it."""
    path = out_dir / RUN_FILE
    if devices is None or not path.exists():
        return
    run = json.loads(path.read_text())
    run["devices"] = devices
    path.write_text(json.dumps(run, indent=2) + "\n")
