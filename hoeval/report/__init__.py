"""Leaderboards and reports over scored runs (``summary.json`` + ``per_sample.csv``).

- :func:`build_leaderboard`: several runs (+ published rows) -> Markdown, CSV, JSON and a
  self-contained HTML page with plots and a gallery.
- :func:`build_report`: the same page for one run, written into the run directory.

Lower-level pieces, each usable alone: :mod:`~hoeval.report.runs` (reading runs),
:mod:`~hoeval.report.table` (rows, best values, convention warnings),
:mod:`~hoeval.report.significance` (paired bootstrap), :mod:`~hoeval.report.plots`,
:mod:`~hoeval.report.render` and :mod:`~hoeval.report.gallery` (pictures without OpenGL),
:mod:`~hoeval.report.writers` and :mod:`~hoeval.report.html` (formatting only).
"""

from hoeval.report.build import build_leaderboard, build_report
from hoeval.report.columns import STANDARD_COLUMNS, Column
from hoeval.report.runs import ScoredRun, load_run
from hoeval.report.significance import compare_runs, paired_bootstrap

__all__ = ["build_leaderboard", "build_report", "STANDARD_COLUMNS", "Column", "ScoredRun",
           "load_run", "compare_runs", "paired_bootstrap"]
