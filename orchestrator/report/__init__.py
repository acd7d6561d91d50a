"""Plots (PNG) and one self-contained ``report.html`` of a run directory or of a compare directory.

Three modules, each importing only the one before it:

- ``load``     a run directory read back (:class:`RunData`, :func:`load_run`, :class:`ReportError`)
- ``figures``  one PNG per plot, drawn on Agg canvases without touching the process's backend
- ``html``     the tables and the page (:func:`make_report`, :func:`make_comparison_report`)

The package re-exports the public names: ``from orchestrator.report import make_report``. Importing
it never calls ``matplotlib.use`` nor imports pyplot.
"""

from orchestrator.report.html import make_comparison_report, make_report
from orchestrator.report.load import ReportError, RunData, load_run

__all__ = ["ReportError", "RunData", "load_run", "make_comparison_report", "make_report"]
