"""The same campaign on a local Ray instance gives the local engine's table: the same
runs, the same metrics (simulate and lock-step are deterministic). Each sweep is the
command, in a process of its own: Ray leaves its signal handlers and threads behind in
whatever process called ray.init."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="the cluster extra is not installed: pip install 'mobets[cluster]'")

from mobets.campaign.table import read_table  # noqa: E402

MOBETS = Path(sys.executable).parent / "mobets"
CAMPAIGN = """
[campaign]
name = "on-ray"
duration_s = 0.5
[axes]
controller = ["eso-nftsm", "nftsm"]
"""


def _sweep(path: Path, out: Path, *engine: str) -> list[dict]:
    r = subprocess.run([str(MOBETS), "sweep", str(path), "--out", str(out), "--workers", "2", *engine],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "2 run, 0 already there, 0 not done" in r.stdout
    return read_table(out / "campaign.csv")


def test_a_campaign_on_ray_is_the_local_one(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN)
    here = _sweep(path, tmp_path / "local")
    there = _sweep(path, tmp_path / "ray", "--engine", "ray")
    assert [r["run"] for r in there] == [r["run"] for r in here] and all(r["status"] == "done" for r in there)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert strip(there) == strip(here)
    assert (tmp_path / "ray" / "runs" / here[0]["run"] / "metrics.json").is_file()
