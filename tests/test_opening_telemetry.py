"""OpeningTelemetry: the recording opens beside the loop's start, and loses no row."""

from __future__ import annotations

import threading
import time

import numpy as np
from mobets.telemetry.live import OpeningTelemetry


class Recording:
    """Stands in for RerunTelemetry: what submit_rows was given, in order."""

    def __init__(self):
        self.rows: list[np.ndarray] = []

    def submit_rows(self, rows: np.ndarray) -> None:
        self.rows.append(rows)


def chunk(k: int) -> np.ndarray:
    return np.full((3, 2), float(k))


def test_rows_drained_before_the_recording_is_open_reach_it_first_and_in_order():
    may_open, recording = threading.Event(), Recording()

    def open_slowly():
        may_open.wait(5.0)
        return recording

    opening = OpeningTelemetry(open_slowly)
    for k in range(3):
        opening.submit_rows(chunk(k))  # the loop runs; Rerun is still importing
    assert recording.rows == []
    may_open.set()
    while not opening.is_open:
        time.sleep(0.001)
    opening.submit_rows(chunk(3))  # the first row after it opened: the waiting ones go ahead of it
    opening.submit_rows(chunk(4))
    assert opening.result() is recording
    assert [int(r[0, 0]) for r in recording.rows] == [0, 1, 2, 3, 4]


def test_rows_still_waiting_when_the_run_ends_go_in_at_the_end():
    may_open, recording = threading.Event(), Recording()
    opening = OpeningTelemetry(lambda: may_open.wait(5.0) and recording)
    opening.submit_rows(chunk(7))
    may_open.set()
    assert opening.result() is recording
    assert [int(r[0, 0]) for r in recording.rows] == [7]


def test_a_recording_that_could_not_open_takes_nothing_and_the_drain_goes_on():
    opening = OpeningTelemetry(lambda: None)  # open_telemetry said why, once, and gave None
    opening.submit_rows(chunk(1))
    assert opening.result() is None
    opening.submit_rows(chunk(2))  # no error
