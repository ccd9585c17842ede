"""`mobets report DIR [DIR ...] --out DIR`: load the runs, draw the figures, write report.md."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mobets.report.runs import ReportError, Run, load_runs
from mobets.report.table import markdown_table, metrics_csv

REPORT_FILE = "report.md"
CSV_FILE = "metrics.csv"


def _g(value: object, unit: str) -> str:
    return f"{value:g} {unit}" if isinstance(value, (int, float)) else f"? {unit}"


def _run_list(runs: Sequence[Run]) -> list[str]:
    return [f"- **{r.label}**: `{r.path}`: scenario {r.metrics.get('scenario', '?')}, "
            f"{_g(r.metrics.get('rate_hz'), 'Hz')}, {_g(r.metrics.get('duration_s'), 's')}, "
            f"{r.timeseries.rows} ticks, exit {r.metrics.get('exit', '?')}" for r in runs]


def report_markdown(runs: Sequence[Run], figures: Sequence[tuple[str, Path]], out: Path) -> str:
    """The whole report.md: the runs, the metrics tables, the figures by relative path."""
    labels = [r.label for r in runs]
    parts = ["# mobets report: " + " vs ".join(labels), "", "## Runs", "", *_run_list(runs), "",
             "Tracking errors are true-state errors in simulation and on the emulator (docs/metrics.md); "
             "the figures start at t = 0, after the approach to the path's start of a `mobets run`.", "",
             "## Metrics", "", markdown_table(labels, [r.metrics for r in runs]), "## Figures", ""]
    for title, path in figures:
        rel = path.relative_to(out) if path.is_relative_to(out) else path
        parts += [f"### {title}", "", f"![{title}]({rel.as_posix()})", ""]
    return "\n".join(parts)


def _prepare_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ReportError(f"{out}: exists and is not a directory; give --out a directory (it is created if needed)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ReportError(f"{out}: cannot create the output directory ({e.strerror}); choose another --out") from None


def run_report(dirs: list[Path], out: Path, say=lambda line: None) -> list[Path]:
    """Compare the runs in dirs: one PNG per figure, report.md and metrics.csv in out.

    A run whose process was killed before it wrote its files is read from the ticks it
    flushed, and say(line) is told that it is truncated. Returns the files written, the
    figures first in the paper's order. Raises ReportError
    (one line, naming the path) for a directory that is missing or not a run's, a corrupt
    file, or an output directory that cannot be written.
    """
    # matplotlib only here, so that importing mobets.report (and the CLI) stays light.
    from mobets.report.campaign import is_campaign, write_campaign_report
    from mobets.report.figures import figure_order, write_figures

    out = Path(out)
    campaigns = [d for d in dirs if is_campaign(d)]
    if campaigns:
        if len(dirs) > 1:
            raise ReportError(f"{campaigns[0]}: a campaign is reported alone; give one campaign folder, or run folders")
        _prepare_out(out)
        try:
            return write_campaign_report(Path(campaigns[0]), out)
        except OSError as e:
            raise ReportError(f"{e.filename or out}: cannot write it ({e.strerror}); choose another --out") from None
    runs = load_runs([Path(d) for d in dirs])
    for r in runs:
        if r.truncated:
            say(f"warning: {r.path}: {r.metrics['exit_reason']}")
    _prepare_out(out)
    try:
        pngs = write_figures(runs, out)
        titles = dict(figure_order())
        md = out / REPORT_FILE
        md.write_text(report_markdown(runs, [(titles[p.stem], p) for p in pngs], out))
        csv = out / CSV_FILE
        csv.write_text(metrics_csv([r.label for r in runs], [r.metrics for r in runs]))
    except OSError as e:
        raise ReportError(f"{e.filename or out}: cannot write it ({e.strerror}); choose another --out") from None
    return [*pngs, md, csv]
