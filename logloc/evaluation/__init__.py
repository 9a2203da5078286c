"""Evaluation of localized queries: pose errors, threshold shares, recall@N, tables."""

from logloc.evaluation.metrics import (
    DEFAULT_RECALL_AT,
    DEFAULT_RECALL_RADIUS_M,
    DEFAULT_THRESHOLDS,
    QueryResult,
    Thresholds,
    cumulative_error_curve,
    evaluate,
    pose_error,
    query_errors,
    recall_column,
    threshold_column,
)
from logloc.evaluation.report import format_table, thresholds_of, to_json

__all__ = [
    "DEFAULT_RECALL_AT",
    "DEFAULT_RECALL_RADIUS_M",
    "DEFAULT_THRESHOLDS",
    "QueryResult",
    "Thresholds",
    "cumulative_error_curve",
    "evaluate",
    "format_table",
    "pose_error",
    "query_errors",
    "recall_column",
    "threshold_column",
    "thresholds_of",
    "to_json",
]
