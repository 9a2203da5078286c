"""Results people look at: the HTML evaluation report with its figures, and a Foxglove layout."""

from logloc.report.layout import DEFAULT_NAMESPACE, layout_for, read_layout, write_layout
from logloc.report.page import DEFAULT_WORST, INDEX_NAME, ReportSummary, write_report

__all__ = [
    "DEFAULT_NAMESPACE",
    "DEFAULT_WORST",
    "INDEX_NAME",
    "ReportSummary",
    "layout_for",
    "read_layout",
    "write_layout",
    "write_report",
]
