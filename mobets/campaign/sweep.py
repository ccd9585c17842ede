"""`mobets sweep`: a campaign's runs on an engine, resumable, with a progress bar and its table.

DIR holds campaign.toml (the file as it was run), campaign.csv, runs/<run>/ (each run's
usual folder, and campaign_run.json: the spec it was made for) and logs/ (a lock-step
run's output). A second call with the same DIR runs only what is not there yet.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from mobets.campaign.engines import Engine
from mobets.campaign.runs import finished_row
from mobets.campaign.spec import Campaign
from mobets.campaign.table import write_table
from mobets.outputs import prepare_out_dir


@dataclass(frozen=True)
class SweepResult:
    table: Path
    runs: int
    resumed: int  # found finished in DIR
    ran: int
    not_done: tuple[str, ...]  # "run: status" of each run that did not finish
    wall_s: float


def sweep(campaign: Campaign, out_root: Path, engine: Engine, progress: bool = True) -> SweepResult:
    prepare_out_dir(out_root)
    kept = out_root / "campaign.toml"
    if not (kept.exists() and kept.samefile(campaign.path)):  # resumed from its own copy: nothing to copy
        shutil.copyfile(campaign.path, kept)
    start = time.monotonic()
    rows: dict[str, dict] = {}
    todo = []
    for spec in campaign.runs:
        found = finished_row(out_root, spec)
        if found is not None:
            rows[spec.run_id] = found
        else:
            todo.append(spec)
    resumed = len(rows)
    bar = tqdm(total=len(campaign.runs), initial=resumed, unit="run", desc=campaign.name, disable=not progress,
               dynamic_ncols=True, smoothing=0.1)
    try:
        for r in engine.rows(todo, out_root):
            rows[r["run"]] = r
            write_table(out_root, campaign, rows)  # after each run: a campaign cut short keeps its table
            bar.set_postfix_str(f"{r['run']}: {_outcome(r)}", refresh=False)
            bar.update()
    finally:
        bar.close()
        table = write_table(out_root, campaign, rows)
    not_done = tuple(f"{r['run']}: {r['status']}" for r in rows.values() if r["status"] != "done")
    not_done += tuple(f"{s.run_id}: not run" for s in todo if s.run_id not in rows)
    return SweepResult(table, len(campaign.runs), resumed, len(rows) - resumed, not_done, time.monotonic() - start)


def _outcome(r: dict) -> str:
    if r["status"] != "done":
        return r["status"]
    if not r.get("converged"):
        return f"{r.get('exit')}, not converged"
    return f"converged at {r['convergence_time_s']:.2f} s, steady {_mm(r.get('steady_rms_mm'))}"


def _mm(v) -> str:
    return "n/a" if v is None else f"{v:.3f} mm"
