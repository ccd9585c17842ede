"""The run's ticks on disk as they come, so that a killed run leaves what it did.

`mobets run` writes timeseries.csv and metrics.json at its end; a SIGKILL (or a power cut
of the host) comes before that. Meanwhile the parent appends every row it drains from the
ring to ticks.partial.f64 (the rows' float64 values as they lie in memory: no formatting,
a copy's cost), flushed at least every FLUSH_S, beside run.partial.json (the run's header,
the rows' columns and its resolved configuration). That is the parent's work, never the
loop's: the loop's process only fills the ring. A run that ends writes its files and
removes these two; `mobets report` reads a folder that holds only them as a truncated run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from mobets.core.config import MobetsConfig
from mobets.loop.rows import FIELDS, WIDTH

PARTIAL_ROWS = "ticks.partial.f64"
# Row columns that a run written before them lacks: read back as NaN ("not known").
ADDED_LATER = frozenset({"hold"})
PARTIAL_HEADER = "run.partial.json"
FLUSH_S = 0.5


def column_names() -> list[str]:
    return [name if width == 1 else f"{name}_{k}" for name, width in FIELDS.items() for k in range(width)]


class PartialRun:
    def __init__(self, out_dir: Path, header: dict, cfg: MobetsConfig):
        self.out_dir = out_dir
        (out_dir / PARTIAL_HEADER).write_text(json.dumps({**header, "columns": column_names(),
                                                          "config": cfg.model_dump(mode="json")}) + "\n")
        self._f = (out_dir / PARTIAL_ROWS).open("wb")
        self._flushed = time.monotonic()

    def append(self, rows: np.ndarray) -> None:
        self._f.write(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
        self.flush_due()

    def flush_due(self) -> None:
        """Called with each batch and each poll of the drain, rows or none."""
        now = time.monotonic()
        if now - self._flushed >= FLUSH_S:
            self._f.flush()  # the kernel has it: a SIGKILL of this process loses none of it
            self._flushed = now

    def close(self, done: bool) -> None:
        """done: the run's own files are written, and these are no longer needed."""
        self._f.close()
        if done:
            for name in (PARTIAL_ROWS, PARTIAL_HEADER):
                (self.out_dir / name).unlink(missing_ok=True)


def read_partial(directory: Path) -> tuple[dict, np.ndarray] | None:
    """(header, rows) of a run that left only its partial files, None if it left none.
    A last row cut short by the kill is left out. Raises ValueError for a damaged file."""
    header_path, rows_path = directory / PARTIAL_HEADER, directory / PARTIAL_ROWS
    if not (header_path.is_file() and rows_path.is_file()):
        return None
    header = json.loads(header_path.read_text())
    written = header.pop("columns", None)
    now = column_names()
    if not isinstance(written, list) or not set(written) <= set(now) or not set(now) - set(written) <= ADDED_LATER:
        raise ValueError(f"{rows_path}: its columns are not this version's")
    values = np.fromfile(rows_path, dtype=np.float64)
    n = len(values) // len(written)  # a row the kill cut short is left out
    rows = np.full((n, WIDTH), np.nan)
    rows[:, [now.index(c) for c in written]] = values[:n * len(written)].reshape(n, len(written))
    return header, rows
