"""`mobets report`: the paper's figures as PNGs and the runs' metrics side by side.

Importing the package does not import matplotlib (only figures.py does, when a report is
drawn), so the table and the loader stay cheap to import and to test.
"""

from mobets.report.command import run_report
from mobets.report.runs import ReportError

__all__ = ["ReportError", "run_report"]
