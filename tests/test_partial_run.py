"""The ticks a run flushes as it goes (mobets.run.partial): read back whole, a row the
kill cut left out, and removed once the run has written its own files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mobets.loop.rows import WIDTH
from mobets.run.partial import PARTIAL_HEADER, PARTIAL_ROWS, PartialRun, read_partial


def _rows(n: int, start: int = 0) -> np.ndarray:
    rows = np.random.default_rng(start).normal(size=(n, WIDTH))
    rows[:, 0] = (start + np.arange(n)) * 0.004
    return rows


def test_flushed_ticks_read_back_exactly(tmp_path, cfg):
    partial = PartialRun(tmp_path, {"controller": "eso-nftsm", "lockstep": True}, cfg)
    sent = [_rows(7), _rows(5, 7)]
    for batch in sent:
        partial.append(batch)
    partial._f.flush()  # as the next flush would
    header, rows = read_partial(tmp_path)
    assert header["controller"] == "eso-nftsm" and header["config"]["loop"]["rate_hz"] == cfg.loop.rate_hz
    np.testing.assert_array_equal(rows, np.concatenate(sent))
    partial.close(done=False)
    assert (tmp_path / PARTIAL_ROWS).is_file()  # kept: the run did not write its own


def test_a_row_the_kill_cut_short_is_left_out(tmp_path, cfg):
    partial = PartialRun(tmp_path, {"controller": "nftsm"}, cfg)
    partial.append(_rows(3))
    partial.close(done=False)
    path = tmp_path / PARTIAL_ROWS
    path.write_bytes(path.read_bytes() + _rows(1, 3).tobytes()[:40])  # the next row, half written
    _, rows = read_partial(tmp_path)
    np.testing.assert_array_equal(rows, _rows(3))


def test_a_run_that_wrote_its_files_leaves_no_partial_ones(tmp_path, cfg):
    partial = PartialRun(tmp_path, {}, cfg)
    partial.append(_rows(2))
    partial.close(done=True)
    assert not (tmp_path / PARTIAL_ROWS).exists() and not (tmp_path / PARTIAL_HEADER).exists()
    assert read_partial(tmp_path) is None


def test_columns_of_another_version_are_refused(tmp_path, cfg):
    PartialRun(tmp_path, {}, cfg).close(done=False)
    header = json.loads((tmp_path / PARTIAL_HEADER).read_text())
    (tmp_path / PARTIAL_HEADER).write_text(json.dumps({**header, "columns": ["t", "x", "y"]}))
    with pytest.raises(ValueError, match="columns"):
        read_partial(tmp_path)


def test_ticks_of_a_run_from_before_the_hold_column_read_back_with_it_unknown(tmp_path, cfg):
    """A run written before `hold` existed left 55 columns a row: each lands under its own
    name, and the hold is NaN ("not known"), as in its timeseries.csv."""
    partial = PartialRun(tmp_path, {"controller": "nftsm"}, cfg)
    partial.close(done=False)
    header = json.loads((tmp_path / PARTIAL_HEADER).read_text())
    columns = header["columns"]
    older = [c for c in columns if c != "hold"]
    (tmp_path / PARTIAL_HEADER).write_text(json.dumps({**header, "columns": older}))
    sent = _rows(4)
    (tmp_path / PARTIAL_ROWS).write_bytes(np.delete(sent, columns.index("hold"), axis=1).tobytes())
    _, rows = read_partial(tmp_path)
    hold = columns.index("hold")
    assert np.isnan(rows[:, hold]).all()
    np.testing.assert_array_equal(np.delete(rows, hold, axis=1), np.delete(sent, hold, axis=1))
