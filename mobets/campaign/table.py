"""campaign.csv: one row per run, its axes' labels and its metrics, in the campaign's order."""

from __future__ import annotations

import csv
import os
from pathlib import Path

from mobets.campaign.runs import METRIC_COLUMNS
from mobets.campaign.spec import Campaign

TABLE_FILE = "campaign.csv"


def columns(campaign: Campaign) -> list[str]:
    return ["run", *(a.name for a in campaign.axes), "status", *METRIC_COLUMNS, "wall_s"]


def write_table(out_root: Path, campaign: Campaign, rows: dict[str, dict]) -> Path:
    """The table of the rows there are so far (a campaign cut short leaves what it ran),
    written whole and then moved into place, so that a reader never sees half a file."""
    path = out_root / TABLE_FILE
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns(campaign), extrasaction="ignore")
        writer.writeheader()
        for spec in campaign.runs:
            if spec.run_id in rows:
                writer.writerow({k: _cell(v) for k, v in rows[spec.run_id].items()})
    os.replace(tmp, path)
    return path


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def read_table(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))
