"""Every run's own figures: the paper's figures (PNG) and report.md in DIR/figures/, drawn
once the run's files are written, by the same code as `mobets report`.

A real-time run judged against its lock-step twin is drawn with the twin overlaid, so
the figures show what the machine's timing cost. Drawing never changes a run's outcome:
a run whose figures could not be drawn (or whose drawing a Ctrl-C or SIGTERM cut short)
keeps its files and its exit code, and says how to draw them later.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mobets import log
from mobets.signals import sigterm_as_interrupt

FIGURES_DIR = "figures"


@dataclass(frozen=True)
class Figures:
    folder: Path | None  # where they are; None when they could not be drawn
    interrupted: bool = False  # a person cut the drawing short: they want out, not a viewer held open


def draw_run_figures(run_dir: Path, beside: Sequence[Path] = ()) -> Figures:
    """The run's figures (with the runs `beside` it overlaid) into run_dir/figures/; a
    failure or an interrupt is a warning that says how to draw them later, never raised."""
    from mobets.report.command import REPORT_FILE, run_report  # matplotlib: only once a run is over
    from mobets.report.runs import ReportError

    out = Path(run_dir) / FIGURES_DIR
    later = f"`mobets report {run_dir} --out {out}` draws them from the run's files"
    log.get().info("drawing the run's figures (Ctrl-C skips them; --no-figures does next time)")
    try:
        with sigterm_as_interrupt():  # a SIGTERM meanwhile ends the drawing, not the run's close
            run_report([Path(run_dir), *beside], out)
    except KeyboardInterrupt:  # the run's files are written: a person who wants out need not wait for pictures
        log.get().warning(f"figures: interrupted; {later}")
        return Figures(None, interrupted=True)
    except Exception as e:  # noqa: BLE001 - a run's figures are a view of its files, never its outcome
        said = str(e) if isinstance(e, ReportError) else f"{type(e).__name__}: {e}"  # a ReportError is one line already
        log.get().warning(f"figures: {said}; {later}")
        return Figures(None)
    log.get().info(f"figures in {out}/ ({REPORT_FILE} lists them with the metrics)")
    return Figures(out)
