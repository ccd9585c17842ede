"""The same campaign on a local Ray instance gives the local engine's table: the same
runs, the same metrics (simulate and lock-step are deterministic)."""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray", reason="the cluster extra is not installed: pip install 'mobets[cluster]'")

from mobets.campaign.engines import LocalEngine, RayEngine  # noqa: E402
from mobets.campaign.spec import load_campaign  # noqa: E402
from mobets.campaign.sweep import sweep  # noqa: E402
from mobets.campaign.table import read_table  # noqa: E402

CAMPAIGN = """
[campaign]
name = "on-ray"
duration_s = 0.5
[axes]
controller = ["eso-nftsm", "nftsm"]
"""


@pytest.fixture
def local_ray():
    engine = RayEngine(None, workers=2)
    yield engine
    ray.shutdown()


def test_a_campaign_on_ray_is_the_local_one(tmp_path, local_ray):
    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN)
    campaign = load_campaign(path)
    here = read_table(sweep(campaign, tmp_path / "local", LocalEngine(2), progress=False).table)
    there = read_table(sweep(campaign, tmp_path / "ray", local_ray, progress=False).table)
    assert [r["run"] for r in there] == [r["run"] for r in here] and all(r["status"] == "done" for r in there)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert strip(there) == strip(here)
    assert (tmp_path / "ray" / "runs" / here[0]["run"] / "metrics.json").is_file()
